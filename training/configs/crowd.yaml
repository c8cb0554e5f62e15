# SPEC 5.4 at density: 16 bodies start jammed (gaps down to 0.025 m) and sort themselves into a
# lattice formation on the grid graph, compared with the avoidance law. Trained through the
# safety filter; n_nearby fixed at 12 (the default for n >= 13) for transfer to other sizes.
scenario: crowd
overrides: {reward_mode: log_progress, n_nearby: 12, effort_weight: 0.05}
baseline: avoidance
safety_filter: true
timesteps: 40000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
ppo: {learning_rate: 'linear:3e-4'}
# This is the shipped (second) run's config; the first (effort 0.01, constant lr) also
# synchronized every start behind the filter, in 6.9 s instead of 5.9 s (median, seeds 0-9).
