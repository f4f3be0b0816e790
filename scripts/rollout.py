#!/usr/bin/env python
"""Roll out a policy (the logic lives in manip_env.rollout; installed as ``manip-rollout``)."""

from manip_env.rollout import main

if __name__ == "__main__":
    main()
