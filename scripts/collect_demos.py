#!/usr/bin/env python
"""Record planner episodes as a Minari dataset (the logic lives in manip_env.learning.demos)."""

from manip_env.learning.demos import main

if __name__ == "__main__":
    main()
