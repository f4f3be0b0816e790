"""Policies that act in PandaEnv."""

from manip_env.policies.bot import SimBot
from manip_env.policies.planner import PlannerPolicy, PlannerPolicyConfig
from manip_env.policies.scripted import ScriptedPickPlace

__all__ = ["PlannerPolicy", "PlannerPolicyConfig", "ScriptedPickPlace", "SimBot"]
