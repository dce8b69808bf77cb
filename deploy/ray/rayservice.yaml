# PACA on a GPU cluster with KubeRay: `kubectl apply -f deploy/ray/rayservice.yaml` (KubeRay operator 1.x).
# The image is the repository's Dockerfile with the Ray extra:
#   docker build --build-arg PACA_EXTRAS=ray -t <registry>/paca:ray . && docker push <registry>/paca:ray
# serveConfigV2 is deploy/ray/serve.yaml but for the proxy's host (a test keeps the two equal otherwise): in a
# pod it listens on the pod's interfaces, for the Service KubeRay makes, and deploy/ray/networkpolicy.yaml says
# which pods may reach it. The API key comes from a Secret:
#   kubectl create secret generic paca --from-literal=api-key=$(openssl rand -hex 32)
# Robots' bridges point at the Service KubeRay makes for Serve: http://paca-serve-svc:8000.
# Ray's own ports (GCS 6379, dashboard and Jobs API 8265, client 10001, raylets and workers) run code for
# whoever reaches them: Ray's token authentication is on (authOptions, KubeRay 1.5.1 or later) and
#   kubectl apply -f deploy/ray/networkpolicy.yaml
# lets only the Ray pods, the KubeRay operator (the dashboard) and the bridge (Serve) in.
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: paca
spec:
  serveConfigV2: |
    # PACA on Ray Serve: `serve run deploy/ray/serve.yaml` (or `serve deploy` to a running cluster, or
    # `paca serve --ray` for a local one). The same file is the serveConfigV2 of deploy/ray/rayservice.yaml.
    # Settings: each application's `args.settings` (field names of the services' settings) over the
    # replicas' PACA_* environment (`runtime_env.env_vars`).
    # Serve's proxy listens on loopback: open it with `paca serve --ray --host 0.0.0.0` (or here) only where the
    # site's API key is set, and only to the bridge's network (docs/deploy.md, "Several boxes: Ray Serve").
    proxy_location: EveryNode
    http_options:
      host: 0.0.0.0  # the pod's interfaces: the Service and deploy/ray/networkpolicy.yaml decide who reaches it
      port: 8000
    applications:
      - name: model
        route_prefix: /model
        import_path: deploy.ray.deployments:model
        # The model is PACA_MODEL of the replicas' environment (default: the embedded toy model), or
        # args.settings.model (a hub id or a folder, as for compose).
        args:
          settings: {}
        deployments:
          - name: model
            # One card per replica; 0.5 puts two replicas (or two models) on one card.
            ray_actor_options:
              num_cpus: 1
              num_gpus: 1
            # The engine batches what a replica holds; Serve adds a replica when each holds more than
            # target_ongoing_requests (the engine's queue depth), up to max_replicas GPUs.
            autoscaling_config:
              min_replicas: 1
              max_replicas: 4
              target_ongoing_requests: 8
              upscale_delay_s: 10
              downscale_delay_s: 300
            max_ongoing_requests: 64
      - name: matcher
        route_prefix: /matcher
        import_path: deploy.ray.deployments:matcher
        args:
          settings: {}
        deployments:
          - name: matcher
            ray_actor_options:
              num_cpus: 1
            autoscaling_config:
              min_replicas: 2
              max_replicas: 8
              target_ongoing_requests: 2
            max_ongoing_requests: 16
      - name: orchestrator
        route_prefix: /
        import_path: deploy.ray.deployments:orchestrator
        args:
          settings: {}
        deployments:
          - name: orchestrator
            ray_actor_options:
              num_cpus: 0.5
            num_replicas: 2
            max_ongoing_requests: 256
  rayClusterConfig:
    rayVersion: "2.60.0"
    authOptions:
      mode: token  # every GCS, raylet and dashboard call needs the cluster's token (a Secret KubeRay makes)
    enableInTreeAutoscaling: true  # GPU workers follow the model deployment's replicas
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"  # the head runs Serve's controller and proxy, no replicas
        # The operator deploys serveConfigV2 and reads Serve's status through the dashboard, so it listens on
        # the pod's interfaces; the token and deploy/ray/networkpolicy.yaml keep everyone else off it.
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: paca:ray
              env: &env
                - name: PACA_API_KEY
                  valueFrom:
                    secretKeyRef: {name: paca, key: api-key}
                - name: HF_HOME
                  value: /models
                - name: PACA_MODEL  # an SD 1.5 hub id or folder for real goals; this is the embedded toy
                  value: /opt/paca/toy
              ports:
                - {containerPort: 6379, name: gcs}
                - {containerPort: 8265, name: dashboard}
                - {containerPort: 10001, name: client}
                - {containerPort: 8000, name: serve}
              resources:
                limits: {cpu: "2", memory: 8Gi}
                requests: {cpu: "2", memory: 8Gi}
    workerGroupSpecs:
      - groupName: gpu
        replicas: 1
        minReplicas: 1
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: paca:ray
                env: *env
                volumeMounts:
                  - {name: models, mountPath: /models}
                resources:
                  limits: {cpu: "8", memory: 32Gi, nvidia.com/gpu: "1"}
                  requests: {cpu: "8", memory: 32Gi, nvidia.com/gpu: "1"}
            volumes:
              - name: models  # the weights' cache: a PersistentVolumeClaim in production
                emptyDir: {}
      - groupName: cpu  # matchers and orchestrators
        replicas: 1
        minReplicas: 1
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: paca:ray
                env: *env
                resources:
                  limits: {cpu: "4", memory: 8Gi}
                  requests: {cpu: "4", memory: 8Gi}
