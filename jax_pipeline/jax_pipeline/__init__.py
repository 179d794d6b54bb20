"""PSC's JAX pipeline: MJX rough-terrain env, PPO + quantile safety critic, evaluation, figures."""
