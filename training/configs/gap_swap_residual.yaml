# gap_swap with a residual policy: the avoidance law's action plus 0.5 times a learned
# correction (training.policy.residual_action), trained through the safety filter. Where the
# law works the correction can stay small; where it jams the correction must lead past.
scenario: gap_swap
overrides: {reward_mode: log_progress, effort_weight: 0.05, log_progress_c: 1.0e-4,
            c_att: 4.0}
baseline: avoidance
residual: avoidance
residual_scale: 0.5
safety_filter: true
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
# log_progress_c 1e-4 and c_att 4 (the attitude weight in V, which only the reward sees): with
# graph_weight 0.4 the attitude share of V at e_R = eps_R is 2.5e-4 at c_att 1, below the
# default c = 1e-3 where the log stops paying. Earlier runs, with the spheres' surfaces at
# 0.57 < R from the axis, could not learn the last precision at any c: the formation itself
# sat in the spheres' potential (0.03 per body), which hid the errors from the reward.
