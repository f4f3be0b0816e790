#!/usr/bin/env python
"""Learning benchmark (the logic lives in manip_env.learning.bench)."""

from manip_env.learning.bench import main

if __name__ == "__main__":
    main()
