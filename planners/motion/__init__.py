"""Motion: IK (mink), path planning on OMPL (LBKPIECE1 or RRTConnect) and time parameterization."""
