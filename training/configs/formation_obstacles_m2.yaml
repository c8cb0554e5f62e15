# The same task with bodies that move along their nose only (m = 2), compared with SPEC 5.5's
# projected avoidance law (nonholonomic_avoidance), which succeeds in only 18 of 50 starts here
# (twisted attitude equilibria; bodies pinned where an obstacle's repulsion balances the pull).
scenario: formation_obstacles
overrides: {reward_mode: log_progress, constraints: 2, n_nearby: 5, effort_weight: 0.01,
            log_progress_c: 1.0e-4}
baseline: nonholonomic_avoidance
safety_filter: true
timesteps: 40000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
# linear decay: the first m = 2 run (constant lr; nonholonomic_m2_collapsed in
# docs/RESULTS.md) reached 53 % training success at 7.6M agent-steps, then its exploration
# noise collapsed (std 0.03) and the policy with it (0 % at its end)
ppo: {learning_rate: 'linear:3e-4'}
# first run: effort_weight 0.05 (at 0.01 the m = 1 policy, the shipped nonholonomic_m1,
# keeps the synchronized bodies moving and spinning together: invisible to V, 75 % of
# its effort comes after it synchronized)
# second run: effort_weight back to 0.01 (steering a nose-only body takes turning) and
# log_progress_c 1e-4 (at 1e-3 the attitude share of V at eps_R, 1.25e-3, barely pays); the
# first run (effort 0.05, c 1e-3) reached 0 % success in 40M agent-steps
