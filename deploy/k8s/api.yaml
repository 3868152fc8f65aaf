apiVersion: apps/v1
kind: Deployment
metadata:
  name: psfa-api
  namespace: psfa
  labels: {app: psfa, role: api}
spec:
  replicas: 2
  selector:
    matchLabels: {app: psfa, role: api}
  template:
    metadata:
      labels: {app: psfa, role: api}
    spec:
      containers:
        - name: api
          image: psfa:latest
          command: ["uvicorn", "--factory", "service.app:create_app", "--host", "0.0.0.0", "--port", "8000",
                    "--workers", "2"]
          ports:
            - {name: http, containerPort: 8000}
          envFrom:
            - configMapRef: {name: psfa-config}
            - secretRef: {name: psfa-secrets}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {cpu: "2", memory: 2Gi}
          livenessProbe:
            httpGet: {path: /v1/health, port: http}
            periodSeconds: 15
          readinessProbe:
            httpGet: {path: /v1/health/ready, port: http}
            periodSeconds: 10
          volumeMounts:
            - {name: work, mountPath: /var/lib/psfa}
      volumes:
        - name: work
          emptyDir: {sizeLimit: 20Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: psfa-api
  namespace: psfa
spec:
  selector: {app: psfa, role: api}
  ports:
    - {name: http, port: 80, targetPort: http}
