# Client-side balancing: DNS returns one A record per ready pod, so a gRPC
# channel on dns:///gcvla-serve-headless.<namespace>.svc:50051 with the
# round_robin policy spreads calls over every replica (docs/DEPLOY.md shows
# it for the Python client). Only ready pods are listed: a draining replica
# (NOT_SERVING) leaves the answer before its grace period ends.
apiVersion: v1
kind: Service
metadata:
  name: gcvla-serve-headless
  labels:
    app.kubernetes.io/name: gcvla-serve
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: gcvla-serve
    app.kubernetes.io/component: policy-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
