# Non-secret settings shared by the API and the workers. Redis, PostgreSQL and the S3 bucket are
# expected as managed services (or your own charts); point the URLs at them.
apiVersion: v1
kind: ConfigMap
metadata:
  name: psfa-config
  namespace: psfa
data:
  PSFA_ENV: production
  PSFA_BOOTSTRAP_DEV_KEYS: "false"
  PSFA_EMBEDDED_WORKER: "false"
  PSFA_BROKER_URL: redis://redis.psfa.svc:6379/0
  PSFA_STORAGE_URL: s3://psfa-artifacts/k8s
  PSFA_DATA_DIR: /var/lib/psfa
  PSFA_HOST: 0.0.0.0
  PSFA_PORT: "8000"
  PSFA_LOG_LEVEL: INFO
  PSFA_JOB_MAX_ATTEMPTS: "3"
  PSFA_BROKER_VISIBILITY_TIMEOUT_S: "14400"
  AWS_ENDPOINT_URL: http://minio.psfa.svc:9000
  AWS_DEFAULT_REGION: us-east-1
  PYOPENGL_PLATFORM: egl
