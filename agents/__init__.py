"""Learning agents for ebenv: PPO-trained triggers shared by every loop (needs the ``rl`` extra)."""
