from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field, model_validator

from paca.limits import GOAL_ATTEMPTS, MAX_GOAL_ATTEMPTS, MAX_STEPS, MIN_STEPS
from proto import convert
from proto.convert import check_robots_pattern
from proto.identity import MAX_MESSAGE_BYTES, check_identity
from proto.session import endpoints
from services.common.settings import ServiceSettings
from services.robot_bridge import cdr


class BridgeSettings(ServiceSettings):
    """Zenoh side (robots), HTTP side (orchestrator) and the limits between them (`PACA_*` variables)."""

    port: int = Field(8004, validation_alias=AliasChoices("PACA_BRIDGE_PORT", "PACA_PORT"),
                      description="HTTP port of the bridge's /healthz, /readyz and /metrics")
    orchestrator_url: str = Field("http://127.0.0.1:8000", description="the orchestrator (POST /v1/rearrange)")
    orchestrator_api_key: str | None = Field(None, description="sent as `Authorization: Bearer <key>`")
    zenoh_mode: Literal["client", "peer"] = Field("client", description="client: to a router (PACA_ZENOH_CONNECT); "
                                                 "peer: also listens itself (PACA_ZENOH_LISTEN)")
    zenoh_connect: str = Field("tcp/127.0.0.1:7447", description="comma-separated zenoh endpoints")
    zenoh_listen: str | None = Field(None, description="comma-separated endpoints to listen on (peer mode)")
    zenoh_identity: Path | None = Field(None, description="the bridge's folder from `paca certs`: TLS (ca.pem, "
                                        "cert.pem, key.pem; tls/ endpoints) or a login.json (tcp/ endpoints), for a "
                                        "router that checks who may say what")
    zenoh_retry_ms: int = Field(500, ge=10, description="first wait before reconnecting to zenoh; doubles to 4x")
    max_inflight: int = Field(4, ge=1, description="orchestrator calls at once, over all robots (the model "
                              "engine batches them: keep 2 x this within PACA_MAX_BATCH + PACA_QUEUE_SIZE)")
    max_iterations: int = Field(10, ge=0, description="re-observations of one task before it ends INCOMPLETE")
    settle_s: float = Field(0.5, ge=0, description="frames arriving this soon after a plan are not re-observed "
                                               "(the robot is still acting on it)")
    robots: str = Field("*", description="the robot ids this bridge serves: `*` for all, or a zenoh chunk pattern "
                        "such as `lab1-$*`, so that two bridges on one router split the robots between them")
    max_robots: int = Field(256, ge=1, description="robots tracked at once (those whose liveliness token is "
                            "up); more are refused")
    idle_s: float = Field(300.0, gt=0, description="a robot with no running task that sends nothing this long "
                          "lets go of its kept frame")
    max_payload_bytes: int = Field(MAX_MESSAGE_BYTES, ge=1024, description="frames and tasks over this are dropped "
                                   "with an error status; zenoh itself drops those over twice this, unanswered")
    steps: int = Field(50, ge=MIN_STEPS, le=MAX_STEPS, description="DDIM steps asked of the orchestrator")
    goal_attempts: int = Field(GOAL_ATTEMPTS, ge=1, le=MAX_GOAL_ATTEMPTS,
                               description="goals the orchestrator may generate for a task's first plan")
    request_timeout_s: float = Field(1900.0, gt=0, description="one orchestrator call; longer than the "
                                     "orchestrator's PACA_PLAN_TIMEOUT_S, which it is sent as the call's budget")
    retry_budget_s: float = Field(900.0, gt=0, description="how long one call may keep failing on outages (429, "
                                  "502-504, no connection) before its task ends ERROR")
    connect_timeout_s: float = Field(5.0, gt=0, description="connecting to the orchestrator; a failure is an "
                                     "outage, retried within PACA_RETRY_BUDGET_S")
    retry_initial_s: float = Field(0.5, gt=0, description="first wait after an orchestrator outage")
    retry_max_s: float = Field(15.0, gt=0, description="longest wait between retries")
    liveliness_grace_s: float = Field(3.0, ge=0, description="a robot's token may vanish this long (and our "
                                                            "zenoh link must be up this long) before its work stops")
    token_wait_s: float = Field(2.0, ge=0, description="a task that arrives before its robot's liveliness token "
                                "waits this long for it: a token and the task sent just after it may reach the "
                                "bridge in either order")
    ready_poll_s: float = Field(2.0, gt=0, description="how often the orchestrator's /readyz is asked")
    error_interval_s: float = Field(1.0, ge=0, description="a refusal (malformed frame or task, robot limit, no "
                                    "token) is answered at most once per interval per robot and kind")
    record_dir: Path | None = Field(None, description="write one MCAP file per task here ({dir}/{robot}/{task}.mcap:"
                                    " frames, goal, attention, poses, statuses; opens in Foxglove)")
    record_max_bytes: int | None = Field(10 * 2**30, ge=2**20, description="disk budget of the recordings (every "
                                         "file under PACA_RECORD_DIR): the oldest go first; when the ones being "
                                         "written fill it, recording stops with a log line")
    foxglove_port: int | None = Field(None, ge=0, le=65535, description="serve the same channels live on a Foxglove "
                                      "WebSocket server on this port (0: any free port)")
    foxglove_host: str = Field("127.0.0.1", description="the live view's address; another (0.0.0.0) opens every "
                               "robot's frames, goals and prompts to whoever holds its token: with TLS only")
    foxglove_token: str | None = Field(None, description="what a viewer must give (?token= or Authorization: "
                                       "Bearer); default the site's PACA_API_KEY, else one made at start and logged")
    foxglove_origins: str = Field("https://app.foxglove.dev", description="comma-separated Origins a browser "
                                  "viewer may come from; a viewer without one needs the token all the same")
    foxglove_certificate: Path | None = Field(None, description="PEM certificate (chain) of the live view: wss://")
    foxglove_private_key: Path | None = Field(None, description="its PEM private key")
    # ROS 2 robots (docs/ros2.md): served by configuration alone, no PACA code on the robot.
    ros2_robots: str = Field("", description="comma-separated ROS 2 robots, each `id` (its topics under namespace "
                             "`id`) or `id=namespace` (`id=` for topics without a namespace)")
    ros2_keys: Literal["ros2dds", "rmw_zenoh"] = Field("ros2dds", description="how topics appear on zenoh: through "
                                                      "zenoh-bridge-ros2dds, or rmw_zenoh's own keys")
    ros2_domain: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID (rmw_zenoh keys only)")
    ros2_distro: Literal["humble", "jazzy", "kilted"] = Field("jazzy", description="message definitions (and "
                                                            "rmw_zenoh's type hashes) of this ROS 2 release")
    ros2_color_topic: str = Field("/camera/camera/color/image_raw", description="sensor_msgs/Image (rgb8, bgr8) or, "
                                  "for a topic ending in /compressed, sensor_msgs/CompressedImage")
    ros2_depth_topic: str = Field("/camera/camera/aligned_depth_to_color/image_raw", description="sensor_msgs/"
                                  "Image registered to colour (16UC1 mm or 32FC1 m); empty for colour only")
    ros2_info_topic: str = Field("/camera/camera/color/camera_info", description="sensor_msgs/CameraInfo of the "
                                 "colour camera; empty for none (pixel plans)")
    ros2_task_topic: str = Field("/paca/task", description="std_msgs/String: a prompt, or a JSON task")
    ros2_output_prefix: str = Field("/paca", description="topics out: {prefix}/picks, /places (PoseArray), "
                                    "/markers (MarkerArray), /plan and /status (String, JSON)")
    ros2_sync_s: float = Field(0.05, ge=0, description="colour and depth stamps this close are one frame")
    ros2_rate_hz: float = Field(2.0, gt=0, description="frames assembled per robot and second, at most (the rest "
                                "are dropped unread: the bridge plans on the latest frame only)")

    @model_validator(mode="after")
    def _identity_complete(self) -> BridgeSettings:
        """An identity with a file missing, or an endpoint it cannot speak, is refused at start, not at connect."""
        if self.zenoh_identity is not None:
            check_identity(self.zenoh_identity, self.connect_endpoints() + self.listen_endpoints())
        return self

    @model_validator(mode="after")
    def _live_view_tls(self) -> BridgeSettings:
        """Both halves of the live view's TLS, readable, or neither: refused at start, not at the first viewer."""
        given = [p for p in (self.foxglove_certificate, self.foxglove_private_key) if p is not None]
        if len(given) == 1:
            raise ValueError("PACA_FOXGLOVE_CERTIFICATE and PACA_FOXGLOVE_PRIVATE_KEY go together")
        for path in given:
            if not path.is_file():
                raise ValueError(f"live view TLS file {path} does not exist")
        return self

    def foxglove_origin_list(self) -> tuple[str, ...]:
        return tuple(o.strip().rstrip("/") for o in self.foxglove_origins.split(",") if o.strip())

    @model_validator(mode="after")
    def _robots_valid(self) -> BridgeSettings:
        try:
            check_robots_pattern(self.robots)
        except ValueError as exc:
            raise ValueError(f"PACA_ROBOTS {exc}") from None
        self.ros2_robot_namespaces()
        return self

    def ros2_robot_namespaces(self) -> dict[str, str]:
        """Robot id -> topic namespace of each configured ROS 2 robot."""
        robots: dict[str, str] = {}
        for entry in filter(None, (e.strip() for e in self.ros2_robots.split(","))):
            robot_id, _, namespace = entry.partition("=")
            robot_id = robot_id.strip()
            if not convert.valid_robot_id(robot_id) or robot_id in robots:
                rule = convert.ID_RULE.format(n=convert.MAX_ROBOT_ID)
                raise ValueError(f"PACA_ROS2_ROBOTS: {entry!r} needs a unique id of {rule}")
            robots[robot_id] = cdr.check_namespace((namespace if "=" in entry else robot_id).strip())
        return robots

    def connect_endpoints(self) -> list[str]:
        return endpoints(self.zenoh_connect)

    def listen_endpoints(self) -> list[str]:
        return endpoints(self.zenoh_listen)
