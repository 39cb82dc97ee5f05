# Evaluator helpers: identical pods that drive routes of the checkpoint the evaluator is scoring, claimed
# from it over zenoh, so one checkpoint is scored by all of them at once (kubectl scale
# deployment/evaluator-helper --replicas=N). Each names itself after its pod, reads the checkpoint from
# the shared volume (so it runs on the learner's node, like the evaluator) and stores nothing; a pod
# that dies has its routes driven again by the others.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator-helper
  labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: evaluator-helper}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: evaluator-helper}
  template:
    metadata:
      labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: evaluator-helper}
    spec:
      terminationGracePeriodSeconds: 30
      affinity:
        podAffinity:
          requiredDuringSchedulingIgnoredDuringExecution:
            - labelSelector:
                matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: learner}
              topologyKey: kubernetes.io/hostname
      containers:
        - name: evaluator-helper
          image: planrl:latest
          imagePullPolicy: IfNotPresent
          command: ["planrl", "evaluator", "--config", "/etc/planrl/evaluator.toml", "--set", "role=\"helper\""]
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - {name: checkpoints, mountPath: /data, readOnly: true}
            - {name: config, mountPath: /etc/planrl/evaluator.toml, subPath: evaluator.toml, readOnly: true}
      volumes:
        - name: checkpoints
          persistentVolumeClaim: {claimName: checkpoints}
        - name: config
          configMap: {name: planrl-config}
