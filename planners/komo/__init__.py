"""KOMO: features, the optimizer's problem (KOMO) and the manipulation vocabulary (ManipulationModelling)."""
