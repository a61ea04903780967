"""Learning to drive: the PPO run config, the policy network and its safetensors export, PPO
training (Stable-Baselines3) and the DAgger warm start."""
