# Robustness maps of Sec 10.3 (docs/sweep.md): each modeling error of Fig 10/11 alone
# (design: each), from 0 to twice the paper's value (data/reference/paper_claims.yaml,
# error_cases b-f: ce 0.2, te 0.4, mde 0.05 m, mre 0.35 rad, dhe 0.2, qe 0.175 rad), for the
# four laws of the tracking task with J^+ and J^T. 6 axes x 9 values x 4 laws x 2 maps = 432
# scenarios of 10 s at Ts = 1 ms: `smvs sweep configs/sweeps/errors_sec10_3.yaml`.
task: tracking
controllers: [smc-acc, smc-jerk, cont-vel, cont-acc]
jacobians: [pinv, transpose]
design: each
chunk_size: 16
axes:
  ce: {low: 0.0, high: 0.4, num: 9}
  te: {low: 0.0, high: 0.8, num: 9}
  mde: {low: 0.0, high: 0.1, num: 9}
  mre: {low: 0.0, high: 0.7, num: 9}
  dhe: {low: 0.0, high: 0.4, num: 9}
  qe: {low: 0.0, high: 0.35, num: 9}
