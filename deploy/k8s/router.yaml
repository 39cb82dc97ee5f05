# The zenoh router every PlanRL service is a client of: a Deployment of eclipse/zenoh and the Service
# "router", so the services' configs reach it as tcp/router:7447 (the same configs as compose.yaml).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: router}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: router}
    spec:
      containers:
        - name: router
          image: eclipse/zenoh:1.10.2
          args: ["-c", "/etc/zenoh/router.json5"]
          ports:
            - {name: zenoh, containerPort: 7447, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 5
          resources:
            requests: {cpu: 500m, memory: 256Mi}
          volumeMounts:
            - {name: config, mountPath: /etc/zenoh/router.json5, subPath: zenoh-router.json5, readOnly: true}
      volumes:
        - name: config
          configMap: {name: planrl-config}
---
apiVersion: v1
kind: Service
metadata:
  name: router
  labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: router}
spec:
  # ClusterIP: reachable from pods of this namespace as tcp/router:7447. For actors outside the cluster
  # use type LoadBalancer (or NodePort) and connect them to its address (deploy/README.md).
  type: ClusterIP
  selector: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: router}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP}
