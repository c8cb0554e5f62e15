# SPEC 5.1's set-up (4 bodies, the seed's directed graph, holonomic, rendezvous), compared with
# the passivity law. log_progress: V is quadratic, so -V dt and V(t) - V(t + dt) pay almost
# nothing for the last factor of ten of precision that eps_p / eps_R demand (SPEC 6).
# effort_weight: without it the first run synchronized faster than passivity but used 2.3x
# its effort.
scenario: sync
overrides: {reward_mode: log_progress, effort_weight: 0.05}
baseline: passivity
timesteps: 20000000
max_minutes: 30  # the issue's budget per policy on this 2-core machine
num_envs: 32
ppo: {learning_rate: 'linear:3e-4'}
# effort_weight 0.05, not 0.01: at 0.01 the m = 1 policy (the shipped nonholonomic_m1) keeps
# the synchronized bodies moving and spinning together (invisible to V, 75 % of its effort
# comes after it synchronized)
