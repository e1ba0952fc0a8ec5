"""The PPO + ABC learner: networks, losses, rollout storage and the update; engine-free torch."""
