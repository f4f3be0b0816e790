"""PlannerPolicy: the seed's sense-plan-act loop as a Gymnasium policy (observation in, action out).

The policy picks its task's strategy (``strategy.STRATEGIES``: reach, pick and place, push) and
executes the strategy's plans: TOPPRA-timed joint targets streamed at the control rate
(``joint_pos``; in ``joint_delta`` as clipped deltas, in ``ee_delta`` as TCP deltas towards the
planned TCP positions, the plan waiting for the arm); a missed grasp (fingers closed on nothing)
or a slip triggers a replan. Where a strategy has an ee_delta feedback law (pick and place, push)
the law acts instead, so its actions can be imitated and label any state.
"""

from __future__ import annotations

import numpy as np

from manip_env import observation as L
from manip_env import robot
from manip_env.control import CONTROL_MODES
from manip_env.errors import ManipEnvError, check_choice
from manip_env.policies.planner.config import DEFAULT_CONFIG, EpisodeDiagnostics, PlannerPolicyConfig
from manip_env.policies.planner.feedback import turn
from manip_env.policies.planner.perception import DepthPerception, Perception
from manip_env.policies.planner.strategy import GRIPPER, strategy_for
from planners import Config


class PlannerPolicy:
    """``action = policy(obs)`` for every PandaEnv task and control mode: ``joint_pos`` streams the
    planned joint targets; ``joint_delta`` sends clipped deltas from the observed joints towards
    them; ``ee_delta`` sends normalized TCP deltas towards the planned TCP positions (the plan keeps
    the orientation ee_delta's IK holds: fingers down, closing along world x).

    ``expert_action(obs)`` answers for arbitrary observations (DAgger's labels): it replans when
    the state has left the plan (in ee_delta pick-and-place: when the object is not where the
    plan expects it; the arm is steered back onto the planned path from anywhere).

    Attributes:
        strategy: the task's :class:`~.strategy.Strategy` (``policy.strategy.waypoints`` etc.).
        perception: the :class:`~.perception.Perception` that syncs the planning Config.
        diag: this episode's :class:`~.config.EpisodeDiagnostics`.
    """

    def __init__(self, env, config: PlannerPolicyConfig | None = None, seed: int | None = None) -> None:
        u = env.unwrapped
        from manip_env.env import PandaEnv

        if not isinstance(u, PandaEnv):
            raise ManipEnvError(f"PlannerPolicy plans for manip_env's envs (gym.make('manip_env/...')), not "
                                f"{type(u).__name__}")
        check_choice("control_mode of the env", u.control_mode, CONTROL_MODES)
        if u.observation_mode != "full" and u.control_mode not in ("ee_delta", "ee_delta_yaw"):
            raise ManipEnvError(f"PlannerPolicy in {u.control_mode} reads the joints from the observation: make "
                                "the env with observation='full' (Reach observes only the TCP by default; in "
                                "ee_delta it steers the TCP from that)")
        self.env = env
        self.control_mode = u.control_mode
        self.max_joint_delta = getattr(u.controller, "max_joint_delta", None)
        self.max_ee_delta = getattr(u.controller, "max_ee_delta", None)
        self.max_yaw_delta = getattr(u.controller, "max_yaw_delta", None)
        self.cartesian = self.control_mode in ("ee_delta", "ee_delta_yaw")  # TCP deltas: the feedback laws act
        self.yaw_control = self.control_mode == "ee_delta_yaw"  # a 4th entry turns the hand about the vertical
        self.block_gripper = u.block_gripper
        if config is None:  # the packaged defaults (configs/planner_policy.yaml links to them)
            config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, u.task.name)
        self.config = config
        self.dt = u.dt
        self.rng = np.random.default_rng(seed)
        self.perception = (DepthPerception if config.perception == "depth" else Perception)(env, config, self.rng)
        self.C0 = self.perception.C0
        self._fk = self.C0.copy()  # forward kinematics of planned joint targets (ee_delta)
        objects = list(u.layout.objects.values())
        self.carried = objects[0] if objects else None  # the object a grasp holds (strategies set it)
        self.strategy = strategy_for(u.task.name)(self)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` re-seeds the perception noise (same seed, same rollout)."""
        if seed is not None:
            self.rng = self.perception.rng = np.random.default_rng(seed)
        self.queue: list[np.ndarray] = []
        self.diag = EpisodeDiagnostics()
        self.grasp_check_at: int | None = None
        self.carry_left: int | None = None  # steps of the carry still to watch for a slip
        self.carry_steps = 0
        self.done = False
        self.last: np.ndarray | None = None  # the last action, held once the plan has run out
        self.pending: np.ndarray | None = None  # joint_delta, ee_delta: the planned target stepped towards
        self.pending_tcp: np.ndarray | None = None  # ee_delta: its TCP position [m]
        self.waited = 0
        self.planned_object: np.ndarray | None = None  # where the object was when the plan was made
        self.perception.reset()
        self.strategy.reset()

    def warm_up(self, seed: int = 0) -> float:
        """Plan once from the env's reset, untimed by the episodes: numba's kernels compile on first
        use (a minute or two, once per machine) and load from their cache in every new process
        (~0.3 s); the seconds it took. The env and the policy are reset again afterwards."""
        import time

        t = time.perf_counter()
        obs, _ = self.env.reset(seed=seed)
        self.reset(seed=seed)
        if self.env.unwrapped.observation_mode == "full":  # (Reach on the TCP alone plans nothing)
            self.plan(self.state_of(obs))
        self.reset(seed=seed)
        return time.perf_counter() - t

    def sense(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation as perception reports it (``Perception.sense``: with the configured noise)."""
        return self.perception.sense(obs)

    def perceive(self, obs: dict[str, np.ndarray]) -> Config:
        """The planning Config synced from an observation (``Perception.perceive``)."""
        return self.perception.perceive(obs)

    def plan(self, obs: dict[str, np.ndarray]) -> None:
        """Plan from ``obs`` as perception reports it (the strategy fills the queue)."""
        self.strategy.plan(self.sense(obs))

    def tcp_of(self, target: np.ndarray) -> np.ndarray:
        """The TCP position [m] of a planned joint target."""
        self._fk.set_joint_state(target[:7])
        return self._fk.get_frame(GRIPPER).get_position().copy()

    def yaw_of(self, target: np.ndarray) -> float:
        """[rad] the hand's yaw (its x axis about the vertical) at a planned joint target."""
        self._fk.set_joint_state(target[:7])
        R = self._fk.get_frame(GRIPPER).get_rotation_matrix()
        return float(np.arctan2(R[1, 0], R[0, 0]))

    # --- acting ------------------------------------------------------------------------------
    def state_of(self, obs):
        """The state observation the policy reads: ``obs`` itself, or, given a camera env's
        observation (``proprio`` and images, no object pose), its env's privileged state now
        (``state_observation()``): the planner labels a camera policy's states from the simulator."""
        if isinstance(obs, dict) and "observation" not in obs and "proprio" in obs \
                and self.env.unwrapped.obs_mode != "state":
            return self.env.unwrapped.state_observation()
        return obs

    def _check(self, obs) -> None:
        """One observation of this policy's env: a Dict with its keys and shapes."""
        n = self.env.unwrapped.observation_space["observation"].shape[0] \
            if self.env.unwrapped.obs_mode == "state" else self.perception.layout.size
        if not isinstance(obs, dict) or not {"observation", "desired_goal"} <= set(obs):
            raise ManipEnvError(f"PlannerPolicy takes the env's Dict observation (keys observation, "
                                f"achieved_goal, desired_goal), not {type(obs).__name__}")
        shape = np.shape(obs["observation"])
        if shape != (n,):
            raise ManipEnvError(f"PlannerPolicy takes one observation of {n} entries (its env's); got shape "
                                f"{shape} (a vector env's batch: ask one policy per env)")

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        obs = self.state_of(obs)
        self._check(obs)
        obs = self.perception.observe(obs)  # depth perception: the objects as the cameras see them
        if self.strategy.feedback:
            return self.strategy.act(obs)
        if self.control_mode == "joint_pos":
            target = self._next_target(obs)
            return target[:7] if self.block_gripper else target
        # joint_delta / ee_delta: step towards the planned target; the plan advances once the target
        # is within one action's reach (the arm sets the pace), or after a few steps of waiting
        o = obs["observation"]
        if self.pending is None:
            self.pending, self.waited = self._next_target(obs), 0
            if self.cartesian:
                self.pending_tcp = self.tcp_of(self.pending)
        if self.cartesian:
            delta = (self.pending_tcp - o[L.TCP]) / self.max_ee_delta
            if self.yaw_control:
                delta = np.append(delta, turn(self.yaw_of(self.pending), o, self.max_yaw_delta))
        else:
            delta = (self.pending[:7] - o[L.JOINTS]) / self.max_joint_delta
        width = self.pending[7]
        if np.max(np.abs(delta)) <= 1.0 or self.waited >= self.config.max_wait_steps:
            self.pending = None
        else:
            self.waited += 1
        action = np.clip(delta, -1.0, 1.0)
        if not self.block_gripper:
            action = np.append(action, 2.0 * width / robot.GRIPPER_WIDTH_MAX - 1.0)
        return action.astype(np.float32)

    def left_plan(self, obs: dict[str, np.ndarray]) -> bool:
        """Whether the state has left the plan: the TCP farther than ``replan_distance`` from the
        target being tracked, or the object (not yet grasped) moved by more than that since planning."""
        o, d = obs["observation"], self.config.replan_distance
        if self.last is not None and self.diag.phase == "executing":
            if self.cartesian and self.pending_tcp is not None:
                if np.linalg.norm(self.pending_tcp - o[L.TCP]) > d + self.max_ee_delta:
                    return True
            elif np.linalg.norm(self.last[:7] - o[L.JOINTS]) > 10 * d:  # [rad]: about d at the TCP per 0.1 m of arm
                return True
        if self.planned_object is not None and self.carry_left is None and self.grasp_check_at is not None:
            return bool(np.linalg.norm(o[self.carried.pos] - self.planned_object) > d)
        return False

    def expert_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The expert's action at an arbitrary observation (DAgger's labels): it follows its plan
        while the state stays on it and replans from ``obs`` when the state has left it (a held
        object is put down and grasped again; the ee_delta feedback laws need no replanning here)."""
        obs = self.state_of(obs)
        if not self.strategy.feedback and self.left_plan(self.perception.observe(obs)):
            replans, expert = self.diag.replans, self.diag.expert_replans
            self.reset()
            self.diag.replans, self.diag.expert_replans = replans, expert + 1
        return self(obs)

    def _replan(self, o: np.ndarray, failure: str) -> np.ndarray:
        """Drop the plan after a failed grasp or a slip: plan again from here (open fingers, arm
        held) while replans remain, else stop with ``failure``."""
        self.queue, self.carry_left = [], None
        self.diag.replans += 1
        if self.diag.replans > self.config.max_replans:
            self.diag.failure = failure
            self.done = True
        else:
            self.diag.phase = "replan"
        self.last = np.append(o[L.JOINTS], robot.GRIPPER_WIDTH_MAX)
        return self.last

    def _next_target(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The next joint_pos action of the plan (replanning where needed)."""
        o = obs["observation"]
        if not self.queue and not self.done:
            if self.diag.phase == "executing" and self.strategy.plan_again(obs):
                self.plan(obs)  # closed loop: plan again from where the objects ended up
            elif self.diag.phase == "executing":  # the plan ran out: hold the last target
                self.done = True
                self.diag.phase = "done"
            else:
                self.plan(obs)
        if self.grasp_check_at is not None and self.grasp_check_at == 0:
            self.grasp_check_at = None
            if o[L.FINGER_WIDTH] < self.config.min_grasp_width:  # fingers closed on (almost) nothing: the grasp failed
                return self._replan(o, "grasp failed after replanning")
            self.carry_left = self.carry_steps
        if self.carry_left:  # carrying: the object must stay between the fingers
            if o[L.FINGER_WIDTH] < self.config.min_grasp_width or \
                    np.linalg.norm(o[L.TCP] - o[self.carried.pos]) > self.config.slip_distance:
                return self._replan(o, "object slipped out of the grasp after replanning")
        if self.queue:
            if self.grasp_check_at is not None:
                self.grasp_check_at -= 1
            if self.carry_left:
                self.carry_left -= 1
            self.last = self.queue.pop(0)
            return self.last
        return self.last if self.last is not None else np.append(o[L.JOINTS], robot.GRIPPER_WIDTH_MAX)
