# Apply the registry migrations before rolling out a new version (the API also checks at start).
apiVersion: batch/v1
kind: Job
metadata:
  name: psfa-migrate
  namespace: psfa
spec:
  backoffLimit: 3
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: migrate
          image: psfa:latest
          command: ["python", "-m", "service", "migrate"]
          envFrom:
            - configMapRef: {name: psfa-config}
            - secretRef: {name: psfa-secrets}
