# One virtual IP for clients that do not balance themselves (gcvla_client,
# gcvla_loadgen, the Python client's default channel). kube-proxy balances
# connections, not calls: a long-lived HTTP/2 connection stays on one pod
# until the server ages it out (--max_connection_age_s), so clients spread
# again within that time.
apiVersion: v1
kind: Service
metadata:
  name: gcvla-serve
  labels:
    app.kubernetes.io/name: gcvla-serve
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: gcvla-serve
    app.kubernetes.io/component: policy-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
