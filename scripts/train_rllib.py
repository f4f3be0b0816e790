#!/usr/bin/env python
"""RLlib PPO on our envs (the logic lives in manip_env.learning.rllib; needs the [rllib] extra in its own venv)."""

from manip_env.learning.rllib import main

if __name__ == "__main__":
    main()
