# SPEC 5.2 with bodies that move along their nose only (m = 2) on the 5-ring, compared with the
# two-step law (oracle switch; the local switch is reported beside it), which stalls in twisted
# attitude equilibria in 10-16 of 50 starts. n_nearby = 0: bodies do not collide here, so the
# nearby block carries nothing, and without it the layout does not depend on n_agents (the
# policy transfers to other ring sizes). effort_weight: without it learned policies used 2-9x
# the analytic effort in the first probe.
scenario: nonholonomic
overrides: {reward_mode: log_progress, constraints: 2, n_nearby: 0, effort_weight: 0.05}
baseline: nonholonomic
timesteps: 30000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
# linear decay: the first m = 2 run (constant lr; nonholonomic_m2_collapsed in
# docs/RESULTS.md) reached 53 % training success at 7.6M agent-steps, then its exploration
# noise collapsed (std 0.03) and the policy with it (0 % at its end)
ppo: {learning_rate: 'linear:3e-4'}
# effort_weight 0.05, not 0.01: at 0.01 the m = 1 policy (the shipped nonholonomic_m1) keeps
# the synchronized bodies moving and spinning together (invisible to V, 75 % of its effort
# comes after it synchronized)
