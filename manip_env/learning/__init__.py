"""Learning on the envs: demonstrations (Minari), behaviour cloning and DAgger with the planner as
the expert, SAC/TQC + HER seeded with demonstrations, residual RL on the planner, and evaluation."""
