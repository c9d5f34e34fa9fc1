# HTTP (REST, SSE, /metrics) and gRPC of MotionGlot Server.
# gRPC runs over long-lived HTTP/2 connections, which a ClusterIP Service balances per connection,
# not per call: with a few clients, use an L7 proxy or mesh (appProtocol tells it the protocol), or
# client-side round-robin over the headless Service below (dns:///motionglot-grpc:50051).
apiVersion: v1
kind: Service
metadata:
  name: motionglot
  labels:
    app.kubernetes.io/name: motionglot
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: motionglot
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      # "grpc" is what Istio, Linkerd and most ingress controllers recognise; Gateway API
      # implementations that go by the standard names want kubernetes.io/h2c (gRPC is h2c here).
      appProtocol: grpc
---
apiVersion: v1
kind: Service
metadata:
  name: motionglot-grpc
  labels:
    app.kubernetes.io/name: motionglot
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: motionglot
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
