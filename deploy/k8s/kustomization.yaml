# kubectl apply -k deploy/k8s        (kubectl delete -k deploy/k8s to stop; the checkpoints volume goes too)
# Point the image at your registry:   cd deploy/k8s && kustomize edit set image planrl=REGISTRY/planrl:TAG
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: planrl
resources:
  - namespace.yaml
  - configmap.yaml
  - router.yaml
  - learner.yaml
  - actor.yaml
  - evaluator.yaml
  - evaluator-helper.yaml
