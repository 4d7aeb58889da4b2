# Voluntary disruptions (node drains, upgrades) take one replica at a time;
# with the HPA's minReplicas of 2, one keeps serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: gcvla-serve
  labels:
    app.kubernetes.io/name: gcvla-serve
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: gcvla-serve
      app.kubernetes.io/component: policy-server
