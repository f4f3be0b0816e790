"""PlannerPolicy's settings (one frozen dataclass, loaded from YAML) and its per-episode diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manip_env.errors import InvalidOptionError, ManipEnvError, check_choice

PERCEPTIONS = ("state", "depth")


@dataclass(frozen=True)
class PlannerPolicyConfig:
    """Settings of the scripted policy.

    Attributes:
        top_grasps: grasp directions tried for boxes, in order.
        speed: trajectory speed scale in (0, 1].
        torque_limits: time the joint trajectories within the Panda's torque limits as well (the
            carried object's mass at the TCP; ``planners.motion.dynamics``); either way each
            trajectory's peak torque over its limit goes to ``diag.peak_torque``.
        settle_steps: control steps holding a target before the gripper acts.
        close_steps: control steps to close (or open) the gripper.
        max_replans: replans allowed per episode (after a failed grasp, or pushes after the first).
        lift: height [m] of the approach / retract moves.
        min_grasp_width: finger width [m] below which a closed gripper holds nothing.
        slip_distance: [m] while carrying, an object centre farther than this from the TCP has
            slipped (so has one whose fingers close below min_grasp_width): the policy replans.
        obstacle_margin: clearance [m] kept between hand, object and obstacles while moving.
        push_overshoot: [m] how far past the goal a push aims; push_speed: its speed scale;
        push_retry_distance: [m] a push that leaves the object farther than this from the goal is redone;
        push_tilt: [rad] the fingers lean back by this from vertical while pushing (the palm trails).
        max_wait_steps: in joint_delta mode, steps the plan waits for a lagging arm before it moves on.
        replan_distance: [m] expert_action replans when the TCP is this much farther from the
            tracked target than one step, or the object moved this far before the grasp.
        ee_aim_distance, arrive_tolerance, max_tracking_replans: ee_delta pick-and-place follows the
            planned TCP paths aiming this far [m] ahead; it closes (releases) the fingers within
            arrive_tolerance [m] of the grasp (place) point; it replans this many more times.
        push_step, push_lateral_tolerance: ee_delta pushes lead the contact point by up to push_step
            [m] a step and lift off to start again behind the object when the TCP is more than
            push_lateral_tolerance [m] off the line from the goal through the object.
        pose_noise_position, pose_noise_rotation: standard deviations [m], [rad] of Gaussian noise on
            the perceived object x, y and yaw (and the obstacle's x, y), drawn at every (re)plan
            (ee_delta pushes, which do not plan: at every step).
        pose_bias: [m] a constant offset of the perceived x, y of the object and the obstacle (a
            miscalibrated camera), added to any noise.
        perception: 'state' (the objects' poses from the observation, as the simulator has them) or
            'depth' (fitted to points from depth images of ``depth_cameras`` at ``depth_image_size``
            px, rendered from the env's scene: ``perception.DepthPerception``).
        certify_motions: check every KOMO motion between its slices with PathFinder's clearance
            certificate (no configuration on the straight joint-space segment between two slices
            closer than the 1 mm tolerance to a collision); an uncertified motion is replanned with
            the RRT, whose edges are certified the same way.
    """

    top_grasps: tuple[str, ...] = ("xz", "yz")
    speed: float = 0.8
    torque_limits: bool = False
    settle_steps: int = 3
    close_steps: int = 6
    max_replans: int = 2
    lift: float = 0.05
    min_grasp_width: float = 0.01
    obstacle_margin: float = 0.03
    push_overshoot: float = 0.0
    push_speed: float = 0.4
    push_retry_distance: float = 0.02
    push_tilt: float = 0.5
    max_wait_steps: int = 4
    pose_noise_position: float = 0.0
    pose_noise_rotation: float = 0.0
    pose_bias: tuple[float, float] = (0.0, 0.0)
    slip_distance: float = 0.05
    replan_distance: float = 0.03
    ee_aim_distance: float = 0.02
    arrive_tolerance: float = 0.01
    max_tracking_replans: int = 3
    push_step: float = 0.02
    push_lateral_tolerance: float = 0.015
    certify_motions: bool = True
    perception: str = "state"
    depth_cameras: tuple[str, ...] = ("front", "side", "top")  # the top view sees past a pushing hand
    depth_image_size: int = 128

    @classmethod
    def from_yaml(cls, path: str | Path, task: str | None = None) -> "PlannerPolicyConfig":
        """Settings from a YAML file (``configs/planner_policy.yaml``), with its ``tasks[task]`` overrides."""
        import dataclasses

        import yaml

        if not Path(path).is_file():
            raise ManipEnvError(f"PlannerPolicy settings file {path} does not exist (the packaged defaults: "
                                f"{DEFAULT_CONFIG})")
        data = yaml.safe_load(Path(path).read_text()) or {}
        overrides = (data.pop("tasks", None) or {}).get(task, {}) if task else {}
        data.pop("tasks", None)
        data.update(overrides)
        valid = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            check_choice(f"PlannerPolicy setting in {path}", key, tuple(sorted(valid)))
        for key in ("top_grasps", "pose_bias", "depth_cameras"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)

    def __post_init__(self) -> None:
        check_choice("perception", self.perception, PERCEPTIONS)
        from manip_env.sensors import check_cameras, check_image_size

        check_cameras(self.depth_cameras)
        check_image_size(self.depth_image_size)
        try:
            bias = np.asarray(self.pose_bias, dtype=float)
        except (TypeError, ValueError):
            bias = np.zeros(0)
        if bias.shape != (2,) or not np.all(np.isfinite(bias)):
            raise InvalidOptionError("pose_bias", self.pose_bias, "two finite numbers [m]: the x, y offset")


DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "planner_policy.yaml"  # in the package


@dataclass
class EpisodeDiagnostics:
    phase: str = "start"
    planning_time: dict = field(default_factory=dict)
    failure: str | None = None
    replans: int = 0
    expert_replans: int = 0  # expert_action's replans after the state left the plan
    peak_torque: float | None = None  # the planned joint trajectories' largest |torque| / limit (inverse dynamics)
    uncertified_motions: int = 0  # KOMO motions feasible at their slices, not between them (RRT instead)
