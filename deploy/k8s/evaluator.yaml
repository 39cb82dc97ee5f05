# The evaluator: scores every checkpoint the learner announces, reading it from the shared volume, so
# it runs on the learner's node (the volume is ReadWriteOnce). Every replica would score every
# checkpoint into the same results file: to evaluate more suites, add a copy of this Deployment per
# suite (deploy/README.md); replicas stays 1, and Recreate keeps a rollout from running two at once.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
  labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: evaluator}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: evaluator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: evaluator}
    spec:
      terminationGracePeriodSeconds: 30
      affinity:
        podAffinity:
          requiredDuringSchedulingIgnoredDuringExecution:
            - labelSelector:
                matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: learner}
              topologyKey: kubernetes.io/hostname
      containers:
        - name: evaluator
          image: planrl:latest
          imagePullPolicy: IfNotPresent
          command: ["planrl", "evaluator", "--config", "/etc/planrl/evaluator.toml"]
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - {name: checkpoints, mountPath: /data}
            - {name: config, mountPath: /etc/planrl/evaluator.toml, subPath: evaluator.toml, readOnly: true}
      volumes:
        - name: checkpoints
          persistentVolumeClaim: {claimName: checkpoints}
        - name: config
          configMap: {name: planrl-config}
