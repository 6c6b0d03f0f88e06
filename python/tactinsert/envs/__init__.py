"""The Gymnasium insertion env, its config, one attempt, the reward, and a fake stand-in."""
