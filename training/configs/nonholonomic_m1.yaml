# SPEC 5.2 with bodies that cannot side-slip (m = 1) on the 5-ring, compared with the two-step
# law (oracle switch; the local switch is reported beside it), which stalls in twisted
# attitude equilibria in 2-4 of 50 starts. n_nearby = 0: bodies do not collide here, so the
# nearby block carries nothing, and without it the layout does not depend on n_agents (the
# policy transfers to other ring sizes). effort_weight: without it learned policies used 2-9x
# the analytic effort in the first probe.
scenario: nonholonomic
overrides: {reward_mode: log_progress, constraints: 1, n_nearby: 0, effort_weight: 0.01}
baseline: nonholonomic
timesteps: 30000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
# This is the shipped run's config. A second run with effort_weight 0.05 and a linear lr decay
# also synchronized every start but took 17.4 s (median, seeds 0-19) instead of 10.3 s and
# used more effort, not less (52 vs 43 per body; the oracle law uses 5.7): see docs/RESULTS.md.
