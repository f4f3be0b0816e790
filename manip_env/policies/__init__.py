"""Policies that act in PandaEnv."""

from manip_env.policies.scripted import ScriptedPickPlace

__all__ = ["ScriptedPickPlace"]
