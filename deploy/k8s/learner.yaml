# The PPO learner: one pod on a GPU node, writing checkpoints to the "checkpoints" volume at /data.
# Recreate, never two at once: the checkpoints have a single writer.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: checkpoints
  labels: {app.kubernetes.io/name: planrl}
spec:
  # ReadWriteOnce works on every storage class; the evaluator shares it by running on the learner's node
  # (evaluator.yaml). With a ReadWriteMany class, switch here and drop the evaluator's podAffinity.
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 20Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: learner}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: planrl, app.kubernetes.io/component: learner}
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: learner
          image: planrl:latest
          imagePullPolicy: IfNotPresent
          command: ["planrl", "learner", "--config", "/etc/planrl/learner.toml", "--set", "device=\"cuda\""]
          resources:
            requests: {cpu: "4", memory: 16Gi, nvidia.com/gpu: 1}
            limits: {memory: 32Gi, nvidia.com/gpu: 1}
          volumeMounts:
            - {name: checkpoints, mountPath: /data}
            - {name: config, mountPath: /etc/planrl/learner.toml, subPath: learner.toml, readOnly: true}
      volumes:
        - name: checkpoints
          persistentVolumeClaim: {claimName: checkpoints}
        - name: config
          configMap: {name: planrl-config}
