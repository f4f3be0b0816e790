"""The planner as a policy: the seed's sense-plan-act loop for every PandaEnv task.

- ``policy``: :class:`PlannerPolicy`, which picks its task's strategy and executes its plans;
- ``strategy``: the :class:`Strategy` interface and the registry of strategies by task name;
- ``reach``, ``pick_and_place``, ``push``, ``stack``: one strategy each (planning with ManipulationModelling);
- ``perception``: the planning Config synced from observations (with optional pose noise);
- ``feedback``: the ee_delta feedback laws (functions of the state, for imitation and DAgger);
- ``config``: :class:`PlannerPolicyConfig` and the packaged defaults (``DEFAULT_CONFIG``).
"""

from manip_env.policies.planner import pick_and_place, push, reach, stack  # noqa: F401  (they register their strategies)
from manip_env.policies.planner.config import DEFAULT_CONFIG, EpisodeDiagnostics, PlannerPolicyConfig
from manip_env.policies.planner.policy import PlannerPolicy
from manip_env.policies.planner.push import push_orientation
from manip_env.policies.planner.strategy import STRATEGIES, Strategy, register_strategy

__all__ = ["DEFAULT_CONFIG", "STRATEGIES", "EpisodeDiagnostics", "PlannerPolicy", "PlannerPolicyConfig",
           "Strategy", "push_orientation", "register_strategy"]
