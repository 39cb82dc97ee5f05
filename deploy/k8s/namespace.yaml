# Everything of a PlanRL deployment lives in this namespace (kustomization.yaml sets it on every object).
apiVersion: v1
kind: Namespace
metadata:
  name: planrl
  labels: {app.kubernetes.io/name: planrl}
