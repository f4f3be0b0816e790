#!/usr/bin/env python
"""Planner-accelerated learning (the logic lives in manip_env.learning.train)."""

from manip_env.learning.train import main

if __name__ == "__main__":
    main()
