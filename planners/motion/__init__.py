"""Motion: IK (mink), path planning (OMPL RRTConnect) and time parameterization."""
