"""The layout of PandaEnv's ``observation`` vector (``observation="full"``), defined once: the env
writes these slices and the policies, learners and tools read them (PandaEnv's docstring
tabulates them with their units)."""

JOINTS = slice(0, 7)  # arm joint positions [rad]
JOINT_VELOCITIES = slice(7, 14)  # [rad/s]
FINGER_WIDTH = 14  # both fingers [m]
TCP = slice(15, 18)  # TCP position, world frame [m]
TCP_QUAT = slice(18, 22)  # (w, x, y, z)
ROBOT_SIZE = 22  # entries before the object's

OBJECT = slice(22, 25)  # object position [m]
OBJECT_XY = slice(22, 24)  # where perception noise acts: objects rest on the table
OBJECT_QUAT = slice(25, 29)
OBJECT_POSE = slice(22, 29)  # position and quaternion, as MuJoCo's free joint holds them
OBJECT_VELOCITY = slice(29, 32)  # linear, world frame [m/s]
OBJECT_ANGULAR_VELOCITY = slice(32, 35)  # object frame [rad/s]
OBJECT_VELOCITIES = slice(29, 35)
OBJECT_EXTENTS = slice(35, 38)  # full lengths along the object's own axes [m]
OBJECT_SHAPE = slice(38, 41)  # one-hot: box, cylinder, capsule
OBJECT_STATIC = slice(35, 41)  # extents and shape: constant over an episode
OBJECT_SIZE = 19  # entries of the object

OBSTACLE = slice(41, 44)  # obstacle position [m]
OBSTACLE_XY = slice(41, 43)
OBSTACLE_EXTENTS = slice(44, 47)  # full lengths, axis-aligned [m]
OBSTACLE_SIZE = 6

# observation="tcp" (Reach's default, as panda-gym's)
TCP_ONLY = slice(0, 3)
TCP_ONLY_VELOCITY = slice(3, 6)
