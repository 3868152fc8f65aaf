# Celery worker on the 'cpu' queue. Work folders are scratch (emptyDir): inputs and outputs live in S3.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: psfa-worker-cpu
  namespace: psfa
  labels: {app: psfa, role: worker-cpu}
spec:
  replicas: 1
  selector:
    matchLabels: {app: psfa, role: worker-cpu}
  template:
    metadata:
      labels: {app: psfa, role: worker-cpu}
    spec:
      terminationGracePeriodSeconds: 60
      containers:
        - name: worker
          image: psfa:latest
          command: ["python", "-m", "worker", "--queues", "cpu", "--concurrency", "2", "--name", "cpu@%h"]
          envFrom:
            - configMapRef: {name: psfa-config}
            - secretRef: {name: psfa-secrets}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: work, mountPath: /var/lib/psfa}
      volumes:
        - name: work
          emptyDir: {sizeLimit: 50Gi}
