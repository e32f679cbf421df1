"""torchrl baselines of the paper's comparative table: DQN, PG, A3C, PPO (one module each; shared parts in :mod:`agents.baselines.common`)."""
