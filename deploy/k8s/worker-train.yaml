# Celery worker on the 'train' queue. Work folders are scratch (emptyDir): inputs and outputs live in S3.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: psfa-worker-train
  namespace: psfa
  labels: {app: psfa, role: worker-train}
spec:
  replicas: 1
  selector:
    matchLabels: {app: psfa, role: worker-train}
  template:
    metadata:
      labels: {app: psfa, role: worker-train}
    spec:
      terminationGracePeriodSeconds: 300
      containers:
        - name: worker
          image: psfa:latest
          command: ["python", "-m", "worker", "--queues", "train", "--concurrency", "1", "--name", "train@%h"]
          envFrom:
            - configMapRef: {name: psfa-config}
            - secretRef: {name: psfa-secrets}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 8Gi}
          volumeMounts:
            - {name: work, mountPath: /var/lib/psfa}
      volumes:
        - name: work
          emptyDir: {sizeLimit: 50Gi}
