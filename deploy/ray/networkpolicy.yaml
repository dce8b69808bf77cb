# Who may reach the Ray pods of deploy/ray/rayservice.yaml: kubectl apply -f deploy/ray/networkpolicy.yaml
# Reaching Ray's GCS (6379), its dashboard and Jobs API (8265), its client port (10001) or a raylet is running
# code on the cluster, with PACA_API_KEY in its environment. Ray's token is required too (rayservice.yaml's
# authOptions); this keeps the ports themselves closed: Ray pods talk to each other, the KubeRay operator
# reaches the head's dashboard, and only the robot bridge (pods labelled app: paca-bridge) reaches Serve's
# proxy. Set the operator's namespace below if it is not kuberay-system; add an ingress controller's pods
# to the Serve rule if plans are asked from outside the cluster.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: paca-ray
spec:
  podSelector:
    matchLabels:
      ray.io/is-ray-node: "yes"  # every pod KubeRay makes for the cluster
  policyTypes: [Ingress]
  ingress:
    - from:  # the cluster's own pods: GCS, raylets, object transfers, Serve's replicas and handles
        - podSelector:
            matchLabels:
              ray.io/is-ray-node: "yes"
    - from:  # the KubeRay operator: serveConfigV2 and Serve's status, through the head's dashboard
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: kuberay-system
      ports:
        - {protocol: TCP, port: 8265}
    - from:  # the robot bridge: plans, through Serve's proxy (every route but the probes needs the API key)
        - podSelector:
            matchLabels:
              app: paca-bridge
      ports:
        - {protocol: TCP, port: 8000}
