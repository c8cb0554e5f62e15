# SPEC 5.4's task: six holonomic bodies assemble a circle formation through three spherical
# obstacles, compared with the avoidance law. Trained through the safety filter (baselines.safety):
# without it, 72M agent-steps of the first probe still collided in 4 of 20 runs. n_nearby fixed
# at 5 so that the observation layout does not depend on n_agents (transfer to other sizes).
scenario: formation_obstacles
overrides: {reward_mode: log_progress, n_nearby: 5, effort_weight: 0.01}
baseline: avoidance
safety_filter: true
timesteps: 40000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
# linear decay: the first m = 2 run (constant lr; nonholonomic_m2_collapsed in
# docs/RESULTS.md) reached 53 % training success at 7.6M agent-steps, then its exploration
# noise collapsed (std 0.03) and the policy with it (0 % at its end)
ppo: {learning_rate: 'linear:3e-4'}
# This is the shipped run's config. A second run with effort_weight 0.05 succeeded in 18 of 20
# starts behind the filter, took 20 s instead of 7 s and used as much effort: see
# docs/RESULTS.md.
