# Example only: create the real secret with your secret manager or
#   kubectl -n psfa create secret generic psfa-secrets --from-literal=PSFA_SECRET_KEY=... ...
apiVersion: v1
kind: Secret
metadata:
  name: psfa-secrets
  namespace: psfa
type: Opaque
stringData:
  PSFA_SECRET_KEY: replace-with-48-random-characters-replace-with-48-random
  PSFA_DATABASE_URL: postgresql://psfa:CHANGE-ME@postgres.psfa.svc:5432/psfa
  AWS_ACCESS_KEY_ID: psfa
  AWS_SECRET_ACCESS_KEY: CHANGE-ME
