# SPEC 5.4's deadlock on purpose (envs/scenarios.py): two bodies swap places through the gap
# four spheres leave; the avoidance law stops them head-on in the 23 of 50 starts where they
# begin in the wrong order. A learned policy can pass on opposite diagonal lanes. Trained
# through the safety filter.
scenario: gap_swap
overrides: {reward_mode: log_progress, effort_weight: 0.05}
baseline: avoidance
safety_filter: true
timesteps: 30000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
# linear decay: the first m = 2 run reached 41 % success at 8.6M agent-steps, then its
# exploration noise collapsed (std 0.03) and the policy with it (0 % from 11M on)
ppo: {learning_rate: 'linear:3e-4'}
# effort_weight 0.05, not 0.01: at 0.01 the m = 1 policy kept the synchronized bodies moving
# and spinning together (invisible to V, 75 % of its effort came after it synchronized)
