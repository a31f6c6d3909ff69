"""The cell configuration: typed pydantic models loaded from YAML, with environment overrides.

Precedence is **environment > file > defaults**. A key is overridden by an environment variable
named ``ROG_CELL_`` + the key path in upper case with ``__`` between levels, e.g.
``ROG_CELL_SERVER__PORT=8001`` or ``ROG_CELL_MOTION__SPEED_OVERRIDE_PCT=50``. Values are parsed as
YAML scalars or flow sequences (``8001``, ``true``, ``[1, 2, 3]``). ``ROG_CELL_CONFIG`` names the
file itself and is not a key.

Units are SI unless the field name says otherwise (``_deg``, ``_pct``, ``_mm``). Relative file
paths inside the config (``kinematics.urdf``, ...) are resolved against the folder of the YAML file
and then against the shipped ``config/`` folder.

Loading never raises anything but :class:`~rog_cell.cell.errors.ConfigError`, whose message is
one line naming the file (or environment variable), the key and the reason.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError
from .pose import make_transform, rpy_to_matrix

__all__ = [
    "ENV_PREFIX",
    "ENV_CONFIG_PATH",
    "Finite",
    "PoseConfig",
    "RootEvidenceConfig",
    "CradleGeometryConfig",
    "ClosedLoopConfig",
    "RobotSimConfig",
    "RobotFr5Config",
    "GripperSimConfig",
    "GripperFr5ToolConfig",
    "GripperModbusConfig",
    "CameraSimConfig",
    "CameraD405Config",
    "CameraReplayConfig",
    "CameraEmulatedConfig",
    "KinematicsConfig",
    "MotionConfig",
    "PerceptionConfig",
    "ServerConfig",
    "AuthConfig",
    "DatabaseConfig",
    "RetentionConfig",
    "RecoveryConfig",
    "ManualMotionConfig",
    "CalibrationConfig",
    "GripperTimingConfig",
    "PhysicsConfig",
    "SimSceneConfig",
    "SimConfig",
    "LineConfig",
    "LineIoConfig",
    "OpcUaConfig",
    "OpcUaUserConfig",
    "CellConfig",
    "default_config_path",
    "load_config",
    "resolve_path",
]

ENV_PREFIX = "ROG_CELL_"
ENV_CONFIG_PATH = "ROG_CELL_CONFIG"

Finite = Annotated[float, Field(allow_inf_nan=False)]
"""A float that refuses NaN and +-infinity."""
Vec3 = tuple[Finite, Finite, Finite]
Joint6 = tuple[Finite, Finite, Finite, Finite, Finite, Finite]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PoseConfig(_Strict):
    """A rigid pose in config: position in metres, rotation as FR5 ``rpy_deg`` (R = Rz·Ry·Rx)."""

    position_m: Vec3 = (0.0, 0.0, 0.0)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)

    def matrix(self) -> NDArray[np.float64]:
        """The pose as a (4, 4) homogeneous transform in metres."""
        R = rpy_to_matrix(*np.radians(self.rpy_deg))
        return make_transform(R, self.position_m)


# --------------------------------------------------------------------------------------------
# Drivers: one model per kind, combined into discriminated unions (one model per ``kind``).
# --------------------------------------------------------------------------------------------


class RobotSimConfig(_Strict):
    """Simulated FR5: follows trajectories in (scaled) real time."""

    kind: Literal["sim"]
    time_scale: Annotated[float, Field(gt=0.0, le=1000.0)] = 1.0
    """Simulated seconds per wall second (1 = real time; > 1 runs faster, for tests)."""
    state_rate_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 125.0
    initial_joints_rad: Joint6 | None = None
    """Start configuration; ``None`` uses ``motion.home_joints_rad``."""


class RobotFr5Config(_Strict):
    """Real FR5 over the Fairino controller protocol (XML-RPC 20003 plus a state stream)."""

    kind: Literal["fr5"]
    host: str = "192.168.58.2"
    rpc_port: Annotated[int, Field(ge=1, le=65535)] = 20003
    rpc_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0
    state_stream: Literal["cnde", "legacy"] = "cnde"
    """``cnde`` (port 20005, firmware with SDK V3.9.4+) or ``legacy`` (port 20004, SDK <= v2.2.3)."""
    cnde_port: Annotated[int, Field(ge=1, le=65535)] = 20005
    legacy_port: Annotated[int, Field(ge=1, le=65535)] = 20004
    text_port: Annotated[int, Field(ge=1, le=65535)] = 8080
    """The 8080 text channel (PAUSE / RESUME / Stop)."""
    state_period_ms: Annotated[int, Field(ge=8, le=1000)] = 8
    """CNDE output period requested in the subscription, ms."""
    connect_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 2.0
    reconnect_attempts: Annotated[int, Field(ge=0, le=20)] = 3
    """Reconnects tried per failed call (and per state-stream loss) before giving up; never unbounded."""
    reconnect_backoff_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.2
    """First back-off between reconnects; doubles after each failed try (capped at 2 s)."""
    movel_format: Literal["v33", "v12"] = "v33"
    """``v33``: the 33-element MoveL array (robot firmware >= 3.8.5); ``v12``: the old 12-argument form."""
    motion_mode: Literal["servo", "polled", "blocking"] = "servo"
    """How a checked trajectory is executed. ``servo`` (default): the trajectory itself, streamed
    with ServoMoveStart / ServoJ every ``servo_period_s`` / ServoMoveEnd from a dedicated process,
    so path, timing and speed override are the plan's. ``polled`` and ``blocking`` send the
    waypoints as the controller's own point-to-point moves (its profile, not the plan's: the path
    between waypoints and the timing differ): non-blocking moves with completion read from
    motion_done, or blend -1 moves that hold the command call (stops go over a second
    connection)."""
    servo_period_s: Annotated[float, Field(ge=0.001, le=0.016)] = 0.008
    """ServoJ ``cmdT`` and send period, s (the vendor default and recommended value 0.008)."""
    servoj_args: Literal[7, 8] = 8
    """ServoJ's wire arguments: 8 (with ``id``; SDK v2.1.4 / robot 3.8.4 and newer) or 7."""
    servo_max_step_deg: Annotated[float, Field(gt=0.0, le=10.0)] = 1.5
    """Largest joint change between two consecutive ServoJ targets; a trajectory needing more is
    refused before it moves. ASSUMPTION (no source gives the controller's limit): 1.5° per 8 ms
    = 187 °/s, just above the FR5's 180 °/s joint speed. Measure at bring-up."""
    servo_deadline_s: Annotated[float, Field(gt=0.0, le=0.2)] = 0.02
    """A ServoJ that completes later than this after its due time stops the arm (the driver's
    own send-deadline watch), s. ASSUMPTION: the controller's buffering of late targets is
    undocumented; 2.5 periods. Measure at bring-up."""
    servo_settle_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    """After the last target, the arm must be within ``arrive_tolerance_rad`` of it this soon, s."""
    state_stale_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.1
    """No state sample for this long is a lost stream: the arm is stopped and the cell aborts, s."""
    vel_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 100.0
    """Velocity percentage sent with every move (the controller's own profile)."""
    tool: Annotated[int, Field(ge=0, le=14)] = 0
    """Tool frame number used for moves; 0 = the flange (``co``), as the planner assumes."""
    user: Annotated[int, Field(ge=0, le=14)] = 0
    workspace_min_m: Vec3 = (-0.95, -0.95, -0.05)
    """Lower corner of the box in ``base`` every commanded flange position must lie in, m."""
    workspace_max_m: Vec3 = (0.95, 0.95, 1.1)
    joint_margin_rad: Annotated[float, Field(ge=0.0, le=0.2)] = 0.0
    """Joint targets must stay this far inside the model's joint range, rad."""
    arrive_tolerance_rad: Annotated[float, Field(gt=0.0, le=0.1)] = 0.002
    """A move counts as completed when every joint is this close to its target, rad."""


RobotConfig = Annotated[RobotSimConfig | RobotFr5Config, Field(discriminator="kind")]


class GripperTimingConfig(_Strict):
    """How long one gripper action takes on the real cell, by the path its command takes.

    An action (open to a width, or close until blocked) takes ``command_latency_s`` before the
    fingers start, their travel at ``speed_m_s`` (scaled by the action's speed %), then
    ``settle_s`` until the gripper reports the result (the force builds up, the status is read).
    """

    command_latency_s: Annotated[float, Field(ge=0.0, le=10.0)]
    """From the call to the fingers starting to move, s."""
    speed_m_s: Annotated[float, Field(gt=0.0, le=1.0)]
    """Rate of change of the opening at 100 % speed, m/s."""
    settle_s: Annotated[float, Field(ge=0.0, le=10.0)]
    """From the fingers stopping to the action being reported done, s."""
    source: str = ""
    """Where each figure comes from (datasheet, vendor example, measurement, or "assumed")."""


_JODELL_SPEED_M_S = 0.050 / 0.8
"""The full 50 mm stroke in 0.8 s (assumed: no RG52-050 datasheet at hand; measure at bring-up)."""


class GripperSimConfig(_Strict):
    """Simulated Jodell RG52-050 parallel gripper: force-limited fingers in the simulated world,
    timed like the real gripper on the path named by ``timing``."""

    kind: Literal["sim"]
    stroke_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.050
    max_force_n: Annotated[float, Field(gt=0.0, le=500.0)] = 50.0
    """Grip force at 100 % force, N (assumed: no RG52-050 datasheet at hand; measure at bring-up).
    An action at ``force_pct`` squeezes with ``force_pct`` % of it."""
    timing: Literal["tool_port", "modbus"] = "tool_port"
    """Which real command path the simulated gripper is timed as: ``tool_port`` (``MoveGripper``
    through the FR5 controller, gripper kind ``fr5_tool``) or ``modbus`` (the Jodell directly
    over Modbus RTU, gripper kind ``jodell_modbus``)."""
    tool_port: GripperTimingConfig = GripperTimingConfig(
        command_latency_s=1.2,
        speed_m_s=_JODELL_SPEED_M_S,
        settle_s=0.5,
        source=(
            "about 1.8 s per action: the vendor's gripper example (fairino-python-sdk "
            "fm_examples/gripper_example.py) measures MoveGripper at ~1.84 s, blocking or not; "
            "fairino-python-sdk issue 6 (a Jodell user) reports a long delay before the fingers "
            "start. The split into latency and settle is assumed; speed assumed (full stroke 0.8 s)"
        ),
    )
    modbus: GripperTimingConfig = GripperTimingConfig(
        command_latency_s=0.02,
        speed_m_s=_JODELL_SPEED_M_S,
        settle_s=0.15,
        source=(
            "latency: one Modbus RTU write of 3 registers and its reply at 115200 baud (~3 ms on "
            "the wire) plus one 20 ms status poll; settle: force build-up, assumed; speed assumed "
            "(full stroke 0.8 s)"
        ),
    )

    def timing_figures(self) -> GripperTimingConfig:
        """The figures of the configured :attr:`timing` path."""
        return self.tool_port if self.timing == "tool_port" else self.modbus


class GripperFr5ToolConfig(_Strict):
    """Jodell gripper on the FR5 tool port, driven through the controller's gripper calls."""

    kind: Literal["fr5_tool"]
    index: Annotated[int, Field(ge=1, le=8)] = 1
    """Gripper number configured in the controller's web UI."""
    stroke_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.050
    company: Annotated[int, Field(ge=0, le=10)] | None = None
    """``SetGripperConfig`` company code sent at start (``None``: keep the web-UI setting)."""
    device: Annotated[int, Field(ge=0, le=10)] = 0
    max_time_ms: Annotated[int, Field(ge=100, le=30000)] = 5000
    holding_margin_pct: Annotated[float, Field(gt=0.0, le=50.0)] = 3.0
    """Closing that stops this many % short of the target counts as holding an object."""
    poll_period_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02


class GripperModbusConfig(_Strict):
    """Jodell RG gripper directly over Modbus RTU (RS-485 adapter on the host)."""

    kind: Literal["jodell_modbus"]
    port: str = "/dev/ttyUSB0"
    """Serial device, or ``tcp://host:port`` for Modbus RTU framing over TCP (gateways, tests)."""
    baudrate: Annotated[int, Field(ge=1200, le=1000000)] = 115200
    slave_id: Annotated[int, Field(ge=1, le=247)] = 9
    stroke_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.050
    position_closed_high: bool = True
    """Raw position 255 = closed (``True``) or 255 = open (``False``); sources disagree."""
    force_high_byte: bool = True
    """Register 0x03EA holds force in the high byte and speed in the low one (``False``: swapped)."""
    status_function: Literal["holding", "input"] = "holding"
    """Read status with FC 0x03 (holding registers) or FC 0x04 (input registers)."""
    timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.5
    poll_period_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02


GripperConfig = Annotated[
    GripperSimConfig | GripperFr5ToolConfig | GripperModbusConfig, Field(discriminator="kind")
]


class DepthNoiseConfig(_Strict):
    """D405-like depth artefacts of the simulated camera (see docs/devices.md §4)."""

    enabled: bool = True
    subpixel_sigma_px: Annotated[float, Field(ge=0.0, le=1.0)] = 0.08
    """Disparity noise σ_d; axial noise is σ_z = z²·σ_d/(f·B)."""
    baseline_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.018
    quantisation_px: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0 / 32.0
    flying_pixel_band_px: Annotated[int, Field(ge=0, le=5)] = 2
    """Largest width (px) of the mixed-depth band at depth edges; 0 disables flying pixels."""
    hole_fraction: Annotated[float, Field(ge=0.0, le=0.5)] = 0.01
    """Fraction of well-textured pixels lost in random hole blobs (more on weak-texture skin)."""
    flying_pixel_probability: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    """Chance that a pixel inside the edge band takes a mixed foreground/background depth."""
    edge_jump_m: Annotated[float, Field(gt=0.0, le=0.5)] = 0.004
    """Depth step between neighbouring pixels that counts as a depth edge (m)."""
    occlusion_shadow: bool = True
    """Invalidate background seen by the left (reference) imager but hidden from the right one."""
    noise_correlation_px: Annotated[float, Field(ge=0.0, le=5.0)] = 0.8
    """Gaussian σ (px) of the spatial correlation of disparity noise (block matching); 0 = white."""
    weak_texture_sigma_gain: Annotated[float, Field(ge=1.0, le=5.0)] = 1.3
    """Disparity noise multiplier on untextured skin (weak texture weight 1)."""
    weak_texture_hole_gain: Annotated[float, Field(ge=0.0, le=20.0)] = 3.0
    """Extra hole rate on untextured skin: rate = hole_fraction·(1 + gain·weak_texture)."""
    specular_hole_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.35
    """Fraction of specular-highlight pixels (glossy tomato skin) that become holes."""
    min_depth_m: Annotated[float, Field(ge=0.0, le=1.0)] = 0.07
    """Nearer than this the stereo match fails (D405 minimum Z at 848x480): invalid."""
    max_depth_m: Annotated[float, Field(gt=0.0, le=6.5)] = 1.5
    """Farther than this depth is reported invalid."""


class CameraSimConfig(_Strict):
    """Simulated RealSense D405 (aligned RGB and depth from the left imager)."""

    kind: Literal["sim"]
    width: Annotated[int, Field(ge=64, le=1920)] = 848
    height: Annotated[int, Field(ge=48, le=1080)] = 480
    hfov_deg: Annotated[float, Field(gt=10.0, lt=150.0)] = 87.0
    """Horizontal field of view; fx = width / (2·tan(hfov/2)). 87° gives fx ≈ 446 at 848 px."""
    depth_scale_m: Annotated[float, Field(gt=0.0, le=0.01)] = 1e-4
    """Metres per depth unit (the D405 default is 1e-4 m)."""
    noise: DepthNoiseConfig = DepthNoiseConfig()
    rgb_noise_std: Annotated[float, Field(ge=0.0, le=50.0)] = 2.0
    """Gaussian colour sensor noise, in 8-bit grey levels."""
    seed: int = 0
    fps: Annotated[int, Field(ge=1, le=90)] = 30
    """Frame rate of the stream (the D405 offers 5/15/30/60/90 at 848x480): a capture waits for
    the next frame to start."""
    exposure_s: Annotated[float, Field(ge=0.0, le=0.5)] = 0.02
    """Exposure of one frame, s (assumed: auto exposure under even packhouse lighting)."""
    settle_s: Annotated[float, Field(ge=0.0, le=5.0)] = 0.15
    """A capture waits until the arm has been still this long (the wrist rings after a stop), s."""
    true_T_co_ca: PoseConfig | None = PoseConfig(position_m=(0.003, -0.078, 0.062), rpy_deg=(0.6, -0.7, 0.5))
    """Where the simulated camera really sits on the flange (camera optical frame in ``co``); the
    renderer uses it, while perception uses the believed ``kinematics.T_co_ca`` (or the accepted
    hand-eye calibration). The default is 3-4 mm and about 1° off the default
    ``kinematics.T_co_ca``, so calibration visibly corrects it; ``None`` = exactly the configured
    ``kinematics.T_co_ca``."""


class CameraD405Config(_Strict):
    """A real RealSense D405 through pyrealsense2 (extra ``realsense``)."""

    kind: Literal["d405"]
    serial: str | None = None
    """Device serial number; ``None`` takes the first D405 found."""
    width: Annotated[int, Field(ge=64, le=1920)] = 848
    height: Annotated[int, Field(ge=48, le=1080)] = 480
    fps: Annotated[int, Field(ge=1, le=90)] = 30
    filters: tuple[Literal["spatial", "temporal", "hole_filling"], ...] = ()
    """Post-processing filters applied to depth, in order."""
    warmup_frames: Annotated[int, Field(ge=0, le=300)] = 15
    """Frames dropped after start (auto-exposure settles)."""


class CameraReplayConfig(_Strict):
    """A folder of recorded RGB-D frames played back (``rog-cell record`` writes one)."""

    kind: Literal["replay"]
    folder: str
    """Recording folder (``intrinsics.json``, ``index.json``, ``frame_*.npz``), relative to the config."""
    loop: bool = True
    """Start again at the first frame after the last one (``False``: a fault at the end)."""


class CameraEmulatedConfig(_Strict):
    """The emulated cell's RGB-D camera (``rog-cell emulator``), served over loopback: the
    emulator renders its simulated world from its arm's flange and sends each frame; the cell
    gets colour and depth as from a real camera (no ground truth)."""

    kind: Literal["emulated"]
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65535)] = 20100
    connect_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 2.0
    capture_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 10.0
    """Longest a capture may take (the emulator waits for the arm to settle, then renders), s."""


CameraConfig = Annotated[
    CameraSimConfig | CameraD405Config | CameraReplayConfig | CameraEmulatedConfig,
    Field(discriminator="kind"),
]


# --------------------------------------------------------------------------------------------
# Domain sections
# --------------------------------------------------------------------------------------------


class KinematicsConfig(_Strict):
    """The FR5 model and the fixed tool and camera mounts on the flange (``co``)."""

    urdf: str = "fr5.urdf"
    """URDF file of the arm (standard-DH FR5 with a ``flange`` link)."""
    T_co_g: PoseConfig = PoseConfig(position_m=(0.0, 0.0, 0.17))
    """Gripper TCP (midway between the fingertips) in the flange frame."""
    T_co_ca: PoseConfig = PoseConfig(position_m=(0.0, -0.075, 0.06), rpy_deg=(0.0, 0.0, 0.0))
    """Camera optical frame in the flange frame (eye-in-hand; from hand-eye calibration)."""


class MotionConfig(_Strict):
    """Joint-space and Cartesian motion limits (ruckig) and the controller sampling rate."""

    speed_override_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 100.0
    """Global speed override: scales velocity, acceleration and jerk limits."""
    control_rate_hz: Annotated[float, Field(gt=0.0, le=2000.0)] = 125.0
    max_velocity_rad_s: Joint6 = (3.15, 3.15, 3.15, 3.2, 3.2, 3.2)
    max_acceleration_rad_s2: Joint6 = (15.0, 15.0, 15.0, 20.0, 20.0, 20.0)
    max_jerk_rad_s3: Joint6 = (150.0, 150.0, 150.0, 200.0, 200.0, 200.0)
    max_linear_velocity_m_s: Annotated[float, Field(gt=0.0, le=2.0)] = 1.0
    max_linear_acceleration_m_s2: Annotated[float, Field(gt=0.0, le=20.0)] = 4.0
    max_linear_jerk_m_s3: Annotated[float, Field(gt=0.0, le=500.0)] = 40.0
    max_angular_velocity_rad_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.57
    max_angular_acceleration_rad_s2: Annotated[float, Field(gt=0.0, le=50.0)] = 6.0
    max_angular_jerk_rad_s3: Annotated[float, Field(gt=0.0, le=1000.0)] = 60.0
    home_joints_rad: Joint6 = (0.0, -1.5708, -1.5708, -1.5708, 1.5708, 0.0)
    """The arm's rest pose, rad: upper arm up, forearm forward over the table, the flange facing
    down. IK takes the solution nearest the current joints, so this pose also picks the arm's
    branch: elbow up (an elbow-down arm whose base stands level with the table puts its elbow
    housing into the table)."""
    line_tolerance_m: Annotated[float, Field(gt=0.0, le=0.01)] = 0.0005
    """Largest allowed deviation of a straight Cartesian segment from its line."""

    @field_validator("max_velocity_rad_s", "max_acceleration_rad_s2", "max_jerk_rad_s3")
    @classmethod
    def _positive(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if any(v <= 0.0 for v in value):
            raise ValueError("every joint limit must be > 0")
        return value


class SegmenterConfig(_Strict):
    """Which segmentation backend runs, and its files."""

    backend: Literal["builtin", "onnx", "truth"] = "builtin"
    """``truth`` (simulated camera only) uses the renderer's ground-truth masks, to measure the
    rest of the pipeline without segmentation errors."""
    weights: str | None = None
    """Model file; ``None`` uses the shipped built-in weights."""
    class_names: dict[int, str] = {}
    """ONNX backend: model class index → ``<produce>_body`` / ``<produce>_root`` / ``root``."""
    score_threshold: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    precision: Literal["auto", "float32", "bfloat16"] = "auto"
    """Built-in backend: arithmetic of the network. ``auto`` takes ``bfloat16`` where the CPU
    computes it natively (AMX or AVX-512 BF16: about 1.6× faster, same accuracy on the held-out
    renders), else ``float32``."""


class RootEvidenceConfig(_Strict):
    """Where a root is when the frame does not show it plainly (``cell/perception/root_evidence``).
    Thresholds chosen on settled renders of single produce."""

    neck_protrusion_m: Annotated[float, Field(gt=0.0, le=0.02)] = 0.003
    """Body points further than this outside the body's sphere may be an onion's neck, m."""
    neck_min_points: Annotated[int, Field(ge=1)] = 6
    neck_min_resultant: Annotated[float, Field(ge=0.0, le=1.0)] = 0.75
    """The neck's points must point one way: their mean unit direction at least this long."""
    neck_conflict_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 45.0
    """A segmented root pointing within this of the neck is the neck."""
    root_protrusion_max_m: Annotated[float, Field(ge=-0.01, le=0.01)] = 0.0005
    """An onion's root patch whose median point stands out of the bulb's sphere by more than this
    is its neck (a root plate is flat, inside the bulb's curve), m."""
    flat_max: Annotated[float, Field(gt=0.0, le=2.0)] = 0.98
    """A tomato whose height over the table is less than this times its width rests on a pole."""
    min_visible_share: Annotated[float, Field(gt=0.0, le=1.0)] = 0.75
    """The share of a body's silhouette that must be visible to say no calyx is on its top."""
    min_confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.3
    """Evidence weaker than this is not acted on: the cell looks again (a second view)."""


class PerceptionConfig(_Strict):
    """Root segmentation and the plane fit that gives the root normal."""

    segmenter: SegmenterConfig = SegmenterConfig()
    compute_threads: Annotated[int, Field(ge=1, le=64)] | None = 1
    """Threads the service's perception may use (torch intra-op threads), ``None``: torch's
    default (every core). One keeps the other core of a small controller PC free for the event
    loop: two threads compete with the loop and, on a busy machine, wait for each other."""
    estimator: Literal["robust", "svd"] = "robust"
    min_root_points: Annotated[int, Field(ge=3)] = 50
    depth_min_m: Annotated[float, Field(ge=0.0)] = 0.07
    depth_max_m: Annotated[float, Field(gt=0.0)] = 0.6
    prefer_facing_root_deg: Annotated[float, Field(gt=0.0, le=90.0)] | None = 20.0
    """Instance choice: among whole bodies (and among cut ones), prefer those whose root faces the
    camera within about this angle before the score order (``null``: whole bodies, then score, as
    in the paper). A root seen at a grazing angle gives a worse normal."""
    body_prior_sigma_deg: Annotated[float, Field(ge=0.0, le=45.0)] = 0.5
    """``robust`` only: fuse the root-plane normal with the body-centre → root direction, this
    uncertain (degrees); 0 turns it off. Chosen on held-out renders (bench/perception.py)."""
    area_weighted: bool = True
    """``robust`` only: refit the root plane with each point weighted by the surface area it
    stands for (see ``body_prior.surface_area_weights``), which removes the pull of a curved root
    toward the camera. Needs a sphere fit of the body; without one the plain fit is kept."""
    area_weight_min_cos: Annotated[float, Field(gt=0.0, le=1.0)] = 0.4
    """Floor on the cosine of the viewing incidence in the area weights (limits the weight of
    grazing points, whose position is the least certain)."""
    root_erode_px: Annotated[int, Field(ge=0, le=5)] = 0
    """Erode root masks by this many pixels before back-projection (0 = off; reference §4)."""
    root_erode_min_px: Annotated[int, Field(ge=0)] = 400
    """Only erode root masks of at least this many pixels (small or far roots are kept whole)."""
    prefer_isolated: bool = True
    """Instance choice: among whole bodies, take those touching no other first (clearing a table,
    they free the others, and no neighbour is pushed)."""
    root_evidence: RootEvidenceConfig = RootEvidenceConfig()
    """Hidden roots and onion necks."""


class ProduceProfile(_Strict):
    """Grasp parameters of one produce type."""

    root_offset_m: Annotated[float, Field(ge=-0.05, le=0.05)] = 0.01
    """The paper's δ: the target point is ``p_t = c + δ·n`` (signed, along the root normal)."""
    diameter_range_m: tuple[Finite, Finite] = (0.025, 0.065)
    """Plausible produce widths; a body outside this range is not grasped."""
    grasp_force_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 40.0
    grasp_speed_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 100.0
    grasp_depth_m: Annotated[float, Field(ge=-0.03, le=0.03)] = 0.0
    """TCP offset along the approach axis from the estimated body centre (+ = deeper)."""
    density_kg_m3: Annotated[float, Field(gt=100.0, le=3000.0)] = 1000.0
    """Bulk density of the produce (its mass follows from its size), kg/m³."""
    friction: tuple[
        Annotated[float, Field(ge=0.0, le=5.0)],
        Annotated[float, Field(ge=0.0, le=0.1)],
        Annotated[float, Field(ge=0.0, le=0.1)],
    ] = (0.5, 0.005, 0.0003)
    """Skin friction: sliding coefficient, torsional (m, the contact patch diameter) and rolling
    (m, the depth of deformation; it stops a round produce rolling on)."""
    oblateness: Annotated[float, Field(gt=0.3, le=1.5)] = 1.0
    """Typical polar over equatorial diameter (where a regrasp cradle's faces hold it)."""
    max_grip_force_n: Annotated[float, Field(gt=0.0, le=500.0)] = 30.0
    """Bruising bound: the fingers may squeeze it with at most this, N (the grasp force is
    ``grasp_force_pct`` of the gripper's maximum: a config whose force exceeds it is refused)."""
    max_drop_height_m: Annotated[float, Field(gt=0.0, le=0.3)] = 0.05
    """Bruising bound: it may be let go at most this high above what it lands on, m (the
    release point's height over the cup floor, less the produce's half height)."""


def _default_profiles() -> dict[str, ProduceProfile]:
    return {
        # Densities: typical values for fresh tomatoes (~0.98 g/cm³) and onion bulbs
        # (~0.92 g/cm³); frictions: skin on a dry table, typical values. Measure for a site.
        # Bruising bounds (assumed; set them per variety): a ripe tomato is squeezed with at most
        # 20 N and dropped at most 4 cm, a dry onion 35 N and 6 cm.
        "tomato": ProduceProfile(
            root_offset_m=0.01,
            grasp_force_pct=30.0,
            density_kg_m3=980.0,
            friction=(0.5, 0.005, 0.0003),
            oblateness=0.82,
            max_grip_force_n=20.0,
            max_drop_height_m=0.04,
        ),
        "onion": ProduceProfile(
            root_offset_m=0.005,
            grasp_force_pct=50.0,
            density_kg_m3=920.0,
            friction=(0.45, 0.005, 0.0003),
            oblateness=0.97,
            max_grip_force_n=35.0,
            max_drop_height_m=0.06,
        ),
    }


class TableConfig(_Strict):
    """The table top in ``base``: a horizontal rectangle at ``height_m``."""

    height_m: Finite = 0.0
    center_m: tuple[Finite, Finite] = (0.42, 0.0)
    size_m: tuple[Finite, Finite] = (0.45, 0.6)


class FingerGeometryConfig(_Strict):
    """The gripper's fingers around the TCP ``g`` (z = approach, x = closing axis), metres."""

    pad_height_m: Annotated[float, Field(gt=0.0, le=0.1)] = 0.022
    """Extent of a finger pad along z_g, centred on the TCP."""
    width_m: Annotated[float, Field(gt=0.0, le=0.1)] = 0.02
    """Finger extent along y_g."""
    thickness_m: Annotated[float, Field(gt=0.0, le=0.05)] = 0.008
    """Finger extent along x_g (outside the opening)."""
    length_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.06
    """From the gripper body to the fingertip along z_g."""
    body_radius_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.045
    """Radius of the gripper body (a cylinder behind the fingers, along z_g)."""
    preshape_margin_m: Annotated[float, Field(ge=0.002, le=0.05)] = 0.006
    """The fingers open this much wider than the produce for the approach, grasp and release
    (the finger-volume checks use this opening, not the full stroke)."""


class HolderConfig(_Strict):
    """A holder taught as a flange pose ``T_base_co*`` (the gripper placement point follows).

    ``kind: cup`` holds placed produce (jobs place into it); ``kind: cradle`` is a regrasp cradle
    (``cell/planning/cradle``): taught the same way, with the TCP on the middle of its groove's
    bottom line and its x axis along the groove; its shape is ``planning.cradle``."""

    flange_pose: PoseConfig
    kind: Literal["cup", "cradle"] = "cup"
    radius_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.03
    """Inner radius of the holder cup; a placement counts inside within this radius."""
    depth_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.03
    """Height of the cup's wall above its floor, m."""
    floor_below_m: Annotated[float, Field(ge=0.0, le=0.3)] = 0.045
    """How far the cup's floor lies below the taught gripper point ``p_g*``, m (the produce is
    released with its centre at ``p_g*`` and drops to the floor)."""


class CradleGeometryConfig(_Strict):
    """The shape of a regrasp cradle and how it is used (``cell/planning/cradle``), metres."""

    face_angle_deg: Annotated[float, Field(gt=45.0, lt=85.0)] = 60.0
    """Each face rises this far from level (above 45° an oblate produce rests root sideways)."""
    length_m: Annotated[float, Field(gt=0.005, le=0.1)] = 0.02
    """Along the groove: shorter than the smallest produce, so the fingers pass its ends."""
    face_height_m: Annotated[float, Field(gt=0.01, le=0.15)] = 0.04
    """The faces' top edge above the groove's bottom line."""
    face_thickness_m: Annotated[float, Field(gt=0.001, le=0.03)] = 0.006
    release_above_m: Annotated[float, Field(ge=0.0, le=0.03)] = 0.004
    """The produce is let go with its centre this far above where it will rest."""
    view_distance_m: Annotated[float, Field(gt=0.07, le=0.5)] = 0.2
    """The camera looks at a set-down produce from this far (the D405's best range)."""
    view_elevation_deg: Annotated[float, Field(ge=10.0, le=80.0)] = 60.0
    """... from the root's side, this far above level."""


def _default_holders() -> dict[str, HolderConfig]:
    """Two cups on a stand beside the table: their gripper points 12 cm above the table plane and
    10 cm beyond its edge, 12 cm apart. A root-down placement from a side grasp comes in close to
    horizontal, with the wrist and the wrist camera (75 mm off the flange axis) at the cup's
    height: the stand keeps them clear of the table and of the other cup."""
    return {
        "h1": HolderConfig(flange_pose=PoseConfig(position_m=(0.30, -0.40, 0.29), rpy_deg=(180.0, 0.0, 0.0))),
        "h2": HolderConfig(flange_pose=PoseConfig(position_m=(0.42, -0.40, 0.29), rpy_deg=(180.0, 0.0, 0.0))),
        # The regrasp cradle on the same stand, beyond h2: its groove 12 cm above the table plane,
        # across the line from the robot's base (a produce is set down with its root facing the
        # robot, the gripper reaching out level over the table's edge).
        "c1": HolderConfig(
            flange_pose=PoseConfig(position_m=(0.60, -0.45, 0.29), rpy_deg=(180.0, 0.0, 53.0)), kind="cradle"
        ),
    }


class ClosedLoopConfig(_Strict):
    """The pick's own checks of what happened (the paper's future work; ``cell/pick``)."""

    relook: bool = True
    """Look again from wp1, before the descent, where the camera sees the produce from there."""
    replan_shift_m: Annotated[float, Field(gt=0.0, le=0.05)] = 0.006
    """A produce found this far from where it was planned is planned again."""
    grasp_width_tolerance_m: Annotated[float, Field(gt=0.0, le=0.05)] = 0.008
    """A close that reports an opening this much narrower than the produce's width (an empty
    close, a slip) is a missed grasp: the produce is not carried."""
    max_grasp_retries: Annotated[int, Field(ge=0, le=5)] = 2
    """A missed grasp is retried (observed and planned again) this many times."""
    second_view: bool = True
    """When one frame does not say where a produce's root is, look at it from the side."""
    second_view_elevation_deg: Annotated[float, Field(ge=10.0, le=80.0)] = 50.0
    second_view_distance_m: Annotated[float, Field(gt=0.07, le=0.5)] = 0.25
    """The fingertips reach about 0.11 m ahead of the camera: from nearer or lower they meet the table."""
    second_view_azimuths: Annotated[int, Field(ge=1, le=8)] = 4
    """Side views tried (around the produce, the nearest the camera is now first)."""
    holder_look: bool = True
    """After the release, the camera looks into the cup: root-down or misplaced."""
    holder_view_height_m: Annotated[float, Field(gt=0.07, le=0.6)] = 0.2
    """The camera looks straight down into the cup from this far above its floor."""


class PlanningConfig(_Strict):
    """Grasp and placement planning (ROG-Grasp §III-B) and the waypoints wp0…wp5."""

    grasp_mode: Literal["top_down", "along_normal"] = "top_down"
    """``top_down``: the executed grasp (candidates top-down first, then side approaches);
    ``along_normal``: the gripper frame aligned with the target frame, F_g = F_t."""
    observe_flange_pose: PoseConfig = PoseConfig(position_m=(0.42, -0.075, 0.33), rpy_deg=(180.0, 0.0, 0.0))
    """wp0: the flange pose from which the camera observes the table."""
    approach_distance_m: Annotated[float, Field(gt=0.0, le=0.3)] = 0.05
    """wp1 lies this far back from the grasp pose wp2 along the approach axis."""
    place_approach_height_m: Annotated[float, Field(gt=0.0, le=0.3)] = 0.07
    """wp4 lies this far above the placement pose wp5 (the retreat goes straight back up to it)."""
    transfer_height_m: Annotated[float, Field(gt=0.0, le=1.0)] = 0.16
    """Height of the TCP at the reorientation waypoint wp3."""
    table_clearance_m: Annotated[float, Field(ge=0.0, le=0.05)] = 0.004
    top_down_yaws_deg: tuple[Finite, ...] = (0.0, 180.0, 30.0, -30.0, 60.0, -60.0, 90.0)
    """Wrist yaws tried for top-down candidates, relative to the closing axis ⟂ the root's
    horizontal direction."""
    side_rolls_deg: tuple[Finite, ...] = (0.0, 20.0, -20.0, 40.0, -40.0, 60.0, -60.0, 90.0, -90.0)
    """Side approaches perpendicular to n: rotations about n away from the steepest one."""
    side_raise_fractions: tuple[Annotated[float, Field(gt=0.0, le=1.0)], ...] = (0.5, 0.9)
    """After the centred side candidates, the same ones with the TCP raised within the pads: each
    entry moves it up by this fraction of the pad's half extents along y_g and z_g (the body
    centre stays between the pads). Helps where touching neighbours block the centred fingers."""
    place_yaws_deg: tuple[Finite, ...] = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 180.0)
    """Free rotations about vertical tried at the holder, from the taught orientation."""
    max_place_elevation_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = 0.0
    """The gripper approach axis at the holder may point at most this far above horizontal."""
    near_vertical_deg: Annotated[float, Field(ge=0.0, le=45.0)] = 8.0
    """A root normal within this of vertical has no horizontal direction: use ``fixed_yaw_deg``."""
    fixed_yaw_deg: Finite = 0.0
    fingers: FingerGeometryConfig = FingerGeometryConfig()
    profiles: dict[str, ProduceProfile] = Field(default_factory=_default_profiles)
    holders: dict[str, HolderConfig] = Field(default_factory=_default_holders)
    cradle: CradleGeometryConfig = CradleGeometryConfig()
    """The shape of every ``kind: cradle`` holder."""
    regrasp: bool = True
    """A produce that cannot go root-down in one grasp is turned in two, through a cradle."""
    closed_loop: ClosedLoopConfig = ClosedLoopConfig()
    table: TableConfig = TableConfig()


class ServerConfig(_Strict):
    """HTTP service binding, streams, request limits and logging. Loopback unless configured otherwise."""

    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    log_level: Literal["critical", "error", "warning", "info", "debug"] = "info"
    log_format: Literal["console", "json"] = "console"
    """``console``: one readable line per record; ``json``: one JSON object per line (for a log
    collector). Both carry the request id; neither ever carries a token."""
    access_log: bool = True
    """Log one line per HTTP request (method, path without the query, status, duration)."""
    status_rate_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 50.0
    """Rate of the ``/ws/status`` stream (fixed, absolute deadlines), Hz; at most 50."""
    status_queue_size: Annotated[int, Field(ge=1, le=1024)] = 8
    """Per-client queue of the status stream; the oldest message is dropped when it is full."""
    slow_client_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0
    """A stream client whose queue stays full this long is disconnected."""
    events_queue_size: Annotated[int, Field(ge=16, le=100_000)] = 1024
    """Per-client queue of ``/ws/events``; a client that overflows it is disconnected (code
    1013) and catches up by reconnecting with its last sequence number."""
    events_replay_max: Annotated[int, Field(ge=1, le=1_000_000)] = 10_000
    """Most events replayed to a reconnecting client from the database."""
    max_body_bytes: Annotated[int, Field(ge=1024, le=16 * 1024 * 1024)] = 64 * 1024
    """Largest accepted request body (413 beyond it)."""
    max_backup_bytes: Annotated[int, Field(ge=1024, le=256 * 1024 * 1024)] = 16 * 1024 * 1024
    """Largest backup document ``POST /backup/restore`` accepts (calibrations carry their samples)."""
    max_ws_message_bytes: Annotated[int, Field(ge=1024, le=16 * 1024 * 1024)] = 64 * 1024
    """Largest message a client may send on any WebSocket (the connection is closed, code 1009)."""
    max_queued_jobs: Annotated[int, Field(ge=1, le=1_000_000)] = 5000
    """Most jobs waiting in the queue; ``POST /jobs`` answers 429 with ``Retry-After`` beyond it."""
    job_ack_timeout_s: Annotated[float, Field(ge=0.0, le=5.0)] = 0.05
    """``POST /jobs`` waits this long for the new job to be written to the database before it
    answers (normally a millisecond or two); when the database is slow the job stays buffered and
    is written as soon as the database answers."""
    allowed_hosts: tuple[str, ...] = ()
    """Host names (``Host`` header, without the port) the service answers to, besides the
    loopback names and the bind address; ``*`` allows any (not recommended)."""
    allowed_origins: tuple[str, ...] = ()
    """Browser origins (``scheme://host[:port]``) allowed on the WebSockets besides the service's
    own origin."""
    session_ttl_s: Annotated[float, Field(ge=60.0, le=7 * 86_400.0)] = 12 * 3600.0
    """Lifetime of a dashboard session cookie, s."""
    tls_certfile: str | None = None
    """PEM certificate (chain) for HTTPS; recommended for binds beyond loopback, never required."""
    tls_keyfile: str | None = None
    """PEM private key of ``tls_certfile``."""

    @model_validator(mode="after")
    def _tls_pair(self) -> ServerConfig:
        if (self.tls_certfile is None) != (self.tls_keyfile is None):
            raise ValueError("tls_certfile and tls_keyfile go together")
        return self


class AuthConfig(_Strict):
    """Bearer tokens with roles: ``mes`` (jobs), ``operator`` (commands, motion, teaching),
    ``viewer`` (read only, streams). Every role may read.

    Tokens come from this section (or the environment, e.g.
    ``ROG_CELL_AUTH__OPERATOR_TOKENS=[s3cret]``). When none are configured the service uses the
    local token file, generating it on first start (loopback binds only: a non-loopback bind
    without configured tokens is refused).
    """

    mes_tokens: tuple[str, ...] = ()
    operator_tokens: tuple[str, ...] = ()
    viewer_tokens: tuple[str, ...] = ()
    token_file: str = "~/.config/rog-cell/tokens.json"
    """Local tokens (JSON ``{"mes": ..., "operator": ..., "viewer": ...}``), outside the repository."""
    generate_tokens: bool = True
    """Create ``token_file`` with random tokens when no tokens are configured and it is missing."""

    @field_validator("mes_tokens", "operator_tokens", "viewer_tokens")
    @classmethod
    def _long_enough(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        if any(len(t) < 16 for t in value):
            raise ValueError("tokens must be at least 16 characters")
        return value

    def configured(self) -> bool:
        """Whether any token comes from the config or the environment (not the local file)."""
        return bool(self.mes_tokens or self.operator_tokens or self.viewer_tokens)


class CalibrationConfig(_Strict):
    """Eye-in-hand (camera on the flange) calibration with a ChArUco board: acceptance limits,
    sample checks and the automatic pose generation around the board."""

    min_corners: Annotated[int, Field(ge=4, le=1000)] = 12
    """Fewest ChArUco corners a sample needs."""
    max_sample_reprojection_px: Annotated[float, Field(gt=0.0, le=20.0)] = 1.0
    """Largest RMS reprojection error of a sample's board pose, px."""
    min_samples: Annotated[int, Field(ge=3, le=200)] = 6
    """Fewest samples a solve needs."""
    max_samples: Annotated[int, Field(ge=3, le=500)] = 60
    """Most samples a session holds."""
    min_rotation_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 5.0
    """A solve needs relative flange rotations of at least this much (pure translations are
    degenerate: they say nothing of the camera's rotation on the flange)."""
    min_axis_spread: Annotated[float, Field(gt=0.0, le=1.0)] = 0.15
    """Second/first singular value of the relative rotation axes (weighted by angle) below which
    all rotations count as being about one axis (degenerate: the translation along it is lost)."""
    max_rotation_residual_deg: Annotated[float, Field(gt=0.0, le=10.0)] = 0.25
    """Largest RMS spread of the board's orientation in ``base`` across samples for an accept, °."""
    max_translation_residual_m: Annotated[float, Field(gt=0.0, le=0.05)] = 0.0015
    """Largest RMS spread of the board's centre in ``base`` across samples for an accept, m."""
    outlier_threshold: Annotated[float, Field(gt=1.0, le=50.0)] = 3.5
    """A sample is flagged when its residual exceeds this many robust standard deviations (MAD)."""
    outlier_floor_deg: Annotated[float, Field(ge=0.0, le=5.0)] = 0.05
    """Rotation residuals below this never flag a sample, °."""
    outlier_floor_m: Annotated[float, Field(ge=0.0, le=0.01)] = 0.0004
    """Translation residuals below this never flag a sample, m."""
    auto_pose_count: Annotated[int, Field(ge=3, le=100)] = 14
    """Poses generated around the board by the automatic mode (plus one verification pose)."""
    auto_distance_range_m: tuple[Finite, Finite] = (0.22, 0.38)
    """Camera-to-board-centre distances the automatic poses span, m."""
    auto_tilt_range_deg: tuple[Finite, Finite] = (15.0, 30.0)
    """Tilts of the automatic poses from looking straight at the board, °."""
    auto_speed_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 20.0
    """Speed of the automatic moves (manual-motion speed, capped by ``manual_motion.max_speed_pct``)."""
    table_clearance_m: Annotated[float, Field(ge=0.0, le=0.3)] = 0.05
    """Flange, camera and TCP stay at least this far above the table along automatic moves, m."""
    sim_board_center_m: tuple[Finite, Finite] = (0.42, 0.17)
    """Simulation: where on the table (x, y in ``base``) the board lies during a session (beside
    the produce), m."""

    @field_validator("auto_distance_range_m", "auto_tilt_range_deg")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 <= value[0] <= value[1]:
            raise ValueError("range must be (low, high) with 0 <= low <= high")
        return value


class DatabaseConfig(_Strict):
    """SQLite (WAL) persistence of jobs, picks, events, holders and calibration."""

    path: str = "~/.local/state/rog-cell/cell.db"
    """Database file (``~`` expanded; relative paths are taken from the working directory)."""
    write_buffer: Annotated[int, Field(ge=100, le=1_000_000)] = 20_000
    """Writes held in memory while the database does not answer; when it is full the store counts
    as failed (the cell aborts with the reason)."""
    lock_tolerance_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 45.0
    """How long a write lock held by another program is waited out (writes stay buffered and the
    cell runs on) before it counts as a lasting failure, s."""


class RetentionConfig(_Strict):
    """How long events, pick records and finished jobs are kept (pruned in the background)."""

    events_days: Annotated[float, Field(gt=0.0, le=36_500.0)] = 30.0
    events_max: Annotated[int, Field(ge=100, le=100_000_000)] = 1_000_000
    picks_days: Annotated[float, Field(gt=0.0, le=36_500.0)] = 90.0
    picks_max: Annotated[int, Field(ge=10, le=100_000_000)] = 200_000
    jobs_days: Annotated[float, Field(gt=0.0, le=36_500.0)] = 90.0
    """Finished jobs (succeeded, failed, cancelled) older than this go, with their pick records."""
    jobs_max: Annotated[int, Field(ge=10, le=100_000_000)] = 100_000
    records_in_memory: Annotated[int, Field(ge=1, le=100_000)] = 200
    """Recent pick records the controller keeps in memory (the viewer and the dashboard)."""
    interval_s: Annotated[float, Field(ge=1.0, le=86_400.0)] = 600.0
    """Seconds between prunes (the first runs at start)."""


class RecoveryConfig(_Strict):
    """How the cell gets back to work with produce still in the gripper (after Stop, Abort, a fault
    or a restart): a planned, checked put-down, never an opening wherever the arm is."""

    put_down_xy_m: tuple[Finite, Finite] = (0.30, 0.24)
    """A free spot on the table (``base`` x, y, m) where produce that cannot be finished into its
    holder is set down."""
    put_down_clearance_m: Annotated[float, Field(ge=0.0, le=0.05)] = 0.004
    """Height above the table at which the produce's lowest point is released, m."""
    confirm_input_path: str | None = None
    """A local confirmation input read as a file whose first character is ``1`` while pressed
    (e.g. a sysfs GPIO ``value`` file of a push button at the cell). ``None``: the operator
    confirms in the dashboard only."""


class ManualMotionConfig(_Strict):
    """Bounded jog and move for teaching (``/robot/jog``, ``/robot/move``)."""

    max_speed_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 25.0
    """Ceiling on the speed of manual motion, % of the motion limits (v·k, a·k², j·k³)."""
    default_speed_pct: Annotated[float, Field(gt=0.0, le=100.0)] = 10.0
    max_jog_step_m: Annotated[float, Field(gt=0.0, le=0.2)] = 0.05
    """Largest translation of one Cartesian jog step, m."""
    max_jog_step_rad: Annotated[float, Field(gt=0.0, le=0.5)] = 0.2
    """Largest rotation of one jog step (a joint or the tool), rad."""
    workspace_min_m: Vec3 = (-0.7, -0.7, 0.03)
    """Lower corner of the box (in ``base``) the TCP must stay in during manual motion, m."""
    workspace_max_m: Vec3 = (0.7, 0.7, 0.8)
    """Upper corner of the box the TCP must stay in, m."""
    timeout_s: Annotated[float, Field(gt=0.0, le=300.0)] = 60.0
    """Device-time limit of one manual motion, s."""


class ViewerConfig(_Strict):
    """The Viser 3-D scene (``web/scene.py``): its own loopback port, proxied at ``/viser/``."""

    enabled: bool = True
    """Start the 3-D scene with the service."""
    host: str = "127.0.0.1"
    """Bind address of the Viser server (loopback: browsers reach it through ``/viser/``)."""
    port: Annotated[int, Field(ge=0, le=65535)] = 0
    """Viser port; 0 picks a free one (read back after start)."""
    robot_rate_hz: Annotated[float, Field(gt=0.0, le=30.0)] = 15.0
    """Rate of robot joint and gripper updates in the scene, Hz."""
    cloud_rate_hz: Annotated[float, Field(gt=0.0, le=10.0)] = 2.0
    """Most cloud, perception and plan updates per second (only the latest frame is drawn), Hz."""
    max_cloud_points: Annotated[int, Field(ge=100, le=200_000)] = 20_000
    """The captured cloud is subsampled to at most this many points for the browser."""
    path_rate_hz: Annotated[float, Field(gt=0.0, le=250.0)] = 25.0
    """Sampling rate of the planned joint path drawn as the TCP polyline, Hz of trajectory time."""
    show_truth_normal: bool = True
    """In simulation, draw the ground-truth root normal beside the estimate."""


class PhysicsConfig(_Strict):
    """The MuJoCo world that stands in for the physical cell (``sim.world: physics``).

    Contact parameters are pinned here and documented (MuJoCo's defaults where not named):
    elliptic friction cones with ``impratio`` (harder friction: slip starts near the Coulomb limit),
    the Newton solver, the implicit-in-velocity ``implicitfast`` integrator. Every produce contact
    uses full 6-D friction (sliding, torsional, rolling); MuJoCo combines two geoms' frictions by
    the element-wise maximum.
    """

    timestep_s: Annotated[float, Field(gt=0.0002, le=0.005)] = 0.002
    """Physics step, s (MuJoCo's default; stiff pads need at most 0.002)."""
    impratio: Annotated[float, Field(ge=1.0, le=100.0)] = 10.0
    """Ratio of frictional to normal constraint impedance (elliptic cones only)."""
    solver_iterations: Annotated[int, Field(ge=1, le=1000)] = 50
    solver_tolerance: Annotated[float, Field(gt=0.0, le=1e-3)] = 1e-8
    noslip_iterations: Annotated[int, Field(ge=0, le=50)] = 0
    """MuJoCo's no-slip post-pass; 0 (off) keeps slip physical."""
    sleep: bool = True
    """MuJoCo's island sleeping: produce at rest cost no computation until something awake (the
    arm, a falling produce) touches them; they wake then."""
    contact_solref: tuple[Finite, Finite] = (0.005, 1.0)
    """Produce, table and cup contacts: (time constant s, damping ratio)."""
    table_friction: tuple[Finite, Finite, Finite] = (0.5, 0.005, 0.0003)
    """Table top (and cups): sliding, torsional (m), rolling (m)."""
    pad_friction: tuple[Finite, Finite, Finite] = (0.9, 0.01, 0.001)
    """Finger pads (rubber on skin): sliding, torsional (m), rolling (m)."""
    pad_solref: tuple[Finite, Finite] = (0.004, 1.0)
    pad_solimp: tuple[Finite, Finite, Finite, Finite, Finite] = (0.99, 0.999, 0.001, 0.5, 2.0)
    """Finger pads' constraint impedance (MuJoCo solimp): hard enough that a held produce does not
    creep in the fingers under a steady load (soft friction slides slowly instead of sticking)."""
    robot_friction: tuple[Finite, Finite, Finite] = (0.3, 0.005, 0.0001)
    """Arm links, camera and gripper body (painted metal and plastic)."""
    arm_bandwidth_rad_s: Annotated[float, Field(ge=20.0, le=1000.0)] = 150.0
    """Natural frequency of the joint servos that make the simulated arm follow the joints the
    robot reports (critically damped, with velocity feed-forward), rad/s."""
    finger_bandwidth_rad_s: Annotated[float, Field(ge=10.0, le=1000.0)] = 120.0
    """Natural frequency of the finger servos (force-limited to the grip force), rad/s."""
    collision_depth_m: Annotated[float, Field(gt=0.0, le=0.02)] = 0.001
    """A robot part (link, camera, gripper body, finger) deeper than this in the table or a holder
    is a collision."""
    moved_produce_m: Annotated[float, Field(gt=0.0, le=0.05)] = 0.003
    """A produce other than the grasped one that the robot touched and moved farther than this is
    a collision."""
    rest_speed_m_s: Annotated[float, Field(gt=0.0, le=0.1)] = 0.002
    rest_angular_rad_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02
    rest_time_s: Annotated[float, Field(ge=0.0, le=2.0)] = 0.3
    """A produce is at rest once slower than ``rest_speed_m_s`` and ``rest_angular_rad_s`` for
    this long, s."""
    settle_max_s: Annotated[float, Field(gt=0.0, le=30.0)] = 8.0
    """Longest simulated time a scene (or a released produce) is given to come to rest, s."""


class SimSceneConfig(_Strict):
    """What the simulated table holds: produce dropped at random orientations and settled."""

    kind: Literal["tomato", "onion", "mixed"] = "mixed"
    count: tuple[Annotated[int, Field(ge=1, le=8)], Annotated[int, Field(ge=1, le=8)]] = (1, 4)
    """Fewest and most produce per table (a cluster of ``count`` touching or close produce)."""
    drop_height_m: tuple[Finite, Finite] = (0.005, 0.02)
    """Each produce falls from a height drawn in this range (its lowest point above the table), m."""
    restock: bool = True
    """Refill an empty table with the next seeded scene (a feeder), so a long-running simulated
    service never starves."""

    @field_validator("count", "drop_height_m")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not 0 <= value[0] <= value[1]:
            raise ValueError("range must be (low, high) with 0 <= low <= high")
        return value


class SimConfig(_Strict):
    """The simulated world the simulated devices share (used only when a device is simulated)."""

    world: Literal["physics", "kinematic"] = "physics"
    """``physics``: MuJoCo settles the produce, makes every contact and judges every pick;
    ``kinematic``: produce attach to the closed fingers and drop into holders as placed (no
    contacts; fast, for unit tests)."""
    physics: PhysicsConfig = PhysicsConfig()
    scene: SimSceneConfig = SimSceneConfig()
    seed: int = 0
    """Seed of the first scene (restocked scenes follow from it)."""
    success_tilt_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 20.0
    """A placement succeeds when the settled root points within this of straight down."""


class LineIoConfig(_Strict):
    """The line signals on the FR5 controller's digital I/O (``line.source: fr5_io``).

    Inputs are the control box's digital inputs ``DI0``..``DI15`` (read from the controller over
    XML-RPC ``GetDI``), the output a control-box digital output ``DO0``..``DO15`` (``SetDO``).
    A signal without a channel is taken as always true (inputs) or not driven (the output).
    """

    tray_present_di: Annotated[int, Field(ge=0, le=15)] | None = None
    """Digital input that is on while a tray stands in place under the holders."""
    infeed_ready_di: Annotated[int, Field(ge=0, le=15)] | None = None
    """Digital input that is on while the infeed reports produce ready on the table."""
    tray_full_do: Annotated[int, Field(ge=0, le=15)] | None = None
    """Digital output the cell turns on when the tray is full (the line's index request)."""
    poll_period_s: Annotated[float, Field(ge=0.01, le=5.0)] = 0.1
    """How often the inputs are read, s."""


class LineConfig(_Strict):
    """The line around the cell: tray present, tray full (index request) and infeed ready.

    ``source: none`` (default) has no line: a tray is always present and the infeed always ready.
    ``opcua``: the line controller writes ``TrayPresent`` and ``InfeedReady`` over OPC UA (the
    ``opcua`` section must be enabled) and reads ``TrayFull``. ``fr5_io``: the signals are the FR5
    controller's digital inputs and output (``io``). With a line, the cell waits for a tray before
    it moves produce towards the holders (and for the infeed before it observes), rather than
    placing into nothing.
    """

    source: Literal["none", "opcua", "fr5_io"] = "none"
    tray_capacity: Annotated[int, Field(ge=1, le=10_000)] | None = None
    """Placements one tray takes; the cell then raises ``TrayFull`` and waits for the next tray
    (the tray signal going off, then on). ``None``: the cell never asks for an index."""
    io: LineIoConfig = LineIoConfig()


class OpcUaUserConfig(_Strict):
    """One OPC UA user (user name and password identity)."""

    password: Annotated[str, Field(min_length=12, max_length=256)]
    """At least 12 characters; sent only over a signed and encrypted channel."""
    role: Literal["operator", "viewer"] = "operator"
    """``operator`` may call methods and write the line inputs; ``viewer`` reads only."""


class OpcUaConfig(_Strict):
    """The PackML server over OPC UA (OPC 30050), off by default (``server/opcua/``).

    Secure by default: only ``Basic256Sha256`` endpoints (signed and encrypted; a self-signed
    server certificate is generated on first start when none is given), and no anonymous access.
    Writers authenticate with a user name and password from ``users`` or with a client certificate
    found in ``trusted_certificates`` (the X509 identity). Anonymous sessions, when allowed, read
    only.
    """

    enabled: bool = False
    host: str = "127.0.0.1"
    """Bind address (loopback unless configured otherwise)."""
    port: Annotated[int, Field(ge=1, le=65535)] = 4840
    """TCP port (4840 is the OPC UA default)."""
    unit_name: Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,63}$")] = "RogCell"
    """BrowseName of the PackML unit in the ``PackMLObjects`` folder."""
    security: tuple[Literal["Basic256Sha256_SignAndEncrypt", "Basic256Sha256_Sign", "None"], ...] = (
        "Basic256Sha256_SignAndEncrypt",
    )
    """Endpoints offered. ``None`` (no security) is refused unless ``allow_anonymous_read`` and
    no users are configured (a password would travel in plain text)."""
    certificate: str = "~/.local/state/rog-cell/opcua/server-cert.der"
    """Server certificate (DER or PEM); generated (self-signed, 0600 key) when it does not exist."""
    private_key: str = "~/.local/state/rog-cell/opcua/server-key.pem"
    trusted_certificates: str | None = None
    """Folder of trusted client certificates (``*.der``, ``*.pem``). With it, only these clients
    may open a secure channel, and each may authenticate as an operator with its certificate."""
    users: dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.@-]{1,64}$")], OpcUaUserConfig] = {}
    allow_anonymous_read: bool = False
    """Let sessions without identity browse, read and subscribe (never write or call)."""
    design_speed_ppm: Annotated[float, Field(gt=0.0, le=600.0)] = 8.0
    """``MachDesignSpeed``: picks per minute at 100 % speed override. ``MachSpeed`` (the set
    point) is this times the speed override; a remote ``SetMachSpeed`` may only lower it below
    ``motion.speed_override_pct``."""

    @field_validator("security")
    @classmethod
    def _some_endpoint(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        if not value:
            raise ValueError("at least one security policy is needed")
        return value


class CellConfig(_Strict):
    """The whole cell: drivers, kinematics, motion, perception and the service."""

    name: str = "rog-cell"
    robot: RobotConfig = RobotSimConfig(kind="sim")
    gripper: GripperConfig = GripperSimConfig(kind="sim")
    camera: CameraConfig = CameraSimConfig(kind="sim")
    kinematics: KinematicsConfig = KinematicsConfig()
    motion: MotionConfig = MotionConfig()
    perception: PerceptionConfig = PerceptionConfig()
    planning: PlanningConfig = PlanningConfig()
    server: ServerConfig = ServerConfig()
    auth: AuthConfig = AuthConfig()
    database: DatabaseConfig = DatabaseConfig()
    retention: RetentionConfig = RetentionConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    manual_motion: ManualMotionConfig = ManualMotionConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    viewer: ViewerConfig = ViewerConfig()
    sim: SimConfig = SimConfig()
    line: LineConfig = LineConfig()
    opcua: OpcUaConfig = OpcUaConfig()
    source: str = Field(default="<defaults>", exclude=True)
    """Where this config came from (file path); set by :func:`load_config`."""
    base_dir: str = Field(default="", exclude=True)
    """Folder that relative paths in this config are resolved against."""

    @model_validator(mode="after")
    def _line_and_opcua(self) -> CellConfig:
        if self.line.source == "opcua" and not self.opcua.enabled:
            raise ValueError("line.source 'opcua' needs opcua.enabled: true")
        if self.line.source == "fr5_io" and self.robot.kind != "fr5":
            raise ValueError("line.source 'fr5_io' needs robot.kind 'fr5' (the controller's I/O)")
        if isinstance(self.robot, RobotFr5Config) and self.robot.motion_mode == "servo":
            if abs(self.robot.servo_period_s * self.motion.control_rate_hz - 1.0) > 1e-6:
                raise ValueError(
                    f"robot.servo_period_s {self.robot.servo_period_s} s must be 1 / motion.control_rate_hz "
                    f"({1.0 / self.motion.control_rate_hz:g} s): straight segments are planned and checked "
                    "on that grid and streamed sample by sample"
                )
        if "None" in self.opcua.security and self.opcua.users:
            raise ValueError("opcua.security 'None' with opcua.users would send passwords in plain text")
        return self

    @model_validator(mode="after")
    def _gentle_grip(self) -> CellConfig:
        """Each produce's grasp force (``grasp_force_pct`` of the gripper's maximum) within its
        bruising bound ``max_grip_force_n``."""
        max_force = getattr(self.gripper, "max_force_n", None)
        if max_force is None:
            return self
        for name, profile in self.planning.profiles.items():
            force = profile.grasp_force_pct / 100.0 * float(max_force)
            if force > profile.max_grip_force_n + 1e-9:
                raise ValueError(
                    f"planning.profiles.{name}.grasp_force_pct: {profile.grasp_force_pct:g} % of "
                    f"{float(max_force):g} N is {force:g} N, above its max_grip_force_n "
                    f"{profile.max_grip_force_n:g} N"
                )
        return self

    def drivers(self) -> dict[str, str]:
        """The configured driver kinds, e.g. ``{"robot": "sim", "gripper": "sim", ...}``."""
        return {"robot": self.robot.kind, "gripper": self.gripper.kind, "camera": self.camera.kind}


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def default_config_path() -> Path:
    """The shipped default simulated cell, ``config/cell.yaml``."""
    from rog_cell.config import CONFIG_DIR

    return CONFIG_DIR / "cell.yaml"


def resolve_path(config: CellConfig, relative: str) -> Path:
    """Resolve a file named in ``config`` against its folder, then the shipped ``config/``."""
    from rog_cell.config import CONFIG_DIR

    p = Path(relative).expanduser()
    if p.is_absolute():
        return p
    if config.base_dir:
        candidate = Path(config.base_dir) / p
        if candidate.exists():
            return candidate
    return CONFIG_DIR / p


def _env_overrides(env: Mapping[str, str]) -> list[tuple[str, list[str], Any]]:
    """``(variable, key path, value)`` for every ``ROG_CELL_*`` override in ``env``."""
    out: list[tuple[str, list[str], Any]] = []
    for name, raw in sorted(env.items()):
        if not name.startswith(ENV_PREFIX) or name == ENV_CONFIG_PATH:
            continue
        path = [part.lower() for part in name[len(ENV_PREFIX) :].split("__")]
        if not all(path):
            raise ConfigError(f"environment {name}", "", "malformed key (empty part between '__')")
        try:
            value = yaml.safe_load(raw) if raw.strip() else raw
        except yaml.YAMLError:
            value = raw
        out.append((name, path, value))
    return out


def _apply(data: dict[str, Any], path: list[str], value: Any, origin: str) -> None:
    node = data
    for part in path[:-1]:
        child = node.get(part)
        if child is None:
            child = {}
            node[part] = child
        if not isinstance(child, dict):
            raise ConfigError(origin, ".".join(path), f"'{part}' is not a section")
        node = child
    node[path[-1]] = value


def _clean_loc(loc: tuple[Any, ...], data: Any) -> str:
    """Join a pydantic error location, dropping discriminator tags such as ``robot.sim``."""
    parts: list[str] = []
    node = data
    for item in loc:
        if isinstance(node, dict) and node.get("kind") == item and item not in node:
            continue  # the union tag pydantic inserts; it is not a key of the file
        parts.append(str(item))
        if isinstance(node, dict):
            node = node.get(item)
        elif isinstance(node, list) and isinstance(item, int) and item < len(node):
            node = node[item]
        else:
            node = None
    return ".".join(parts)


def load_config(
    path: str | os.PathLike[str] | None = None, *, env: Mapping[str, str] | None = None
) -> CellConfig:
    """Load and validate the cell configuration.

    Args:
        path: YAML file; ``None`` takes ``$ROG_CELL_CONFIG`` or the shipped ``config/cell.yaml``.
        env: environment to read overrides from (default ``os.environ``).

    Returns:
        The validated, frozen :class:`CellConfig`.

    Raises:
        ConfigError: one line, ``<file>: <key>: <reason>``.
    """
    env = os.environ if env is None else env
    if path is None:
        path = env.get(ENV_CONFIG_PATH) or default_config_path()
    file = Path(path)
    source = str(path)
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, "", "file not found") from None
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(source, where, f"invalid YAML ({problem})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, "", f"top level must be a mapping, got {type(data).__name__}")

    origins: dict[str, str] = {}
    for name, key_path, value in _env_overrides(env):
        _apply(data, key_path, value, f"environment {name}")
        origins[".".join(key_path)] = name

    # A driver section that names no kind keeps the default kind (sim), so partial sections and
    # environment overrides such as ROG_CELL_CAMERA__WIDTH work without restating ``kind``.
    for section in ("robot", "gripper", "camera"):
        if isinstance(data.get(section), dict) and "kind" not in data[section]:
            data[section]["kind"] = CellConfig.model_fields[section].default.kind

    for reserved in ("source", "base_dir"):
        if reserved in data:
            raise ConfigError(source, reserved, "reserved key, not settable")
    try:
        cfg = CellConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = tuple(err["loc"])
        msg = err["msg"]
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            loc, msg = loc[:-1], "wrong number of values"  # a fixed-length list is too short
        key = _clean_loc(loc, data)
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif "input" in err and not isinstance(err["input"], dict | list):
            msg = f"{msg} (got {err['input']!r})"
        origin = next(
            (f"environment {v}" for k, v in origins.items() if key.startswith(k) or k.startswith(key)), source
        )
        extra = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise ConfigError(origin, key, msg + extra) from None
    return cfg.model_copy(update={"source": source, "base_dir": str(file.resolve().parent)})
