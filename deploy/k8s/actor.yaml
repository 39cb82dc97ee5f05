# Actors: identical pods, as many as the cluster has cores for (kubectl scale deployment/actor --replicas=N).
# Each names itself after its pod (actor_id empty: the host name) and runs num_envs env processes
# (actor.toml): request that many cores.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: actor}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: actor}
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: actor
          image: planrl:latest
          imagePullPolicy: IfNotPresent
          command: ["planrl", "actor", "--config", "/etc/planrl/actor.toml"]
          resources:
            requests: {cpu: "4", memory: 4Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - {name: config, mountPath: /etc/planrl/actor.toml, subPath: actor.toml, readOnly: true}
      volumes:
        - name: config
          configMap: {name: planrl-config}
