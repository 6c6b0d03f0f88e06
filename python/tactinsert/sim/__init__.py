"""The simulated world: the object catalogue, the MuJoCo scenes, the robot, rigid transforms."""
