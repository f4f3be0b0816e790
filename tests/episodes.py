"""Helpers shared by the policy tests."""


def run_episode(env, policy, seed):
    """One episode of ``policy`` from ``env.reset(seed=seed)``; the last step's info."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
    return info
