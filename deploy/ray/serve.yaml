# PACA on Ray Serve: `serve run deploy/ray/serve.yaml` (or `serve deploy` to a running cluster, or
# `paca serve --ray` for a local one). The same file is the serveConfigV2 of deploy/ray/rayservice.yaml.
# Settings: each application's `args.settings` (field names of the services' settings) over the
# replicas' PACA_* environment (`runtime_env.env_vars`).
# Serve's proxy listens on loopback: open it with `paca serve --ray --host 0.0.0.0` (or here) only where the
# site's API key is set, and only to the bridge's network (docs/deploy.md, "Several boxes: Ray Serve").
proxy_location: EveryNode
http_options:
  host: 127.0.0.1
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
