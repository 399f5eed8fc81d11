# The paper's claims that our numbers must reproduce (conventions §9).
C1: {claim: "PBVS camera path is a straight line in 3D from C to C*", where: "Fig 2"}
C2: {claim: "SMC and its continuous equivalent give nearly the same qd (acc) / qdd (jerk) in sliding mode", where: "Fig 5, 9"}
C3: {claim: "in positioning, the deviation of the SMC's e from its continuous equivalent's e is about 10x larger with J^T than with J^+", where: "Sec 9.2, Fig 5"}
C4: {claim: "tracking error always below 0.7 mm for SMC (ideal case)", where: "Sec 10.2"}
C5: {claim: "chattering band about Ts u+ (41), larger with J^T", where: "Sec 4.5, 10.2"}
C6: {claim: "under each modeling error (b)-(f), SMC J^+ error stays about as in (a); the continuous law's grows by orders of magnitude; SMC J^T in between", where: "Fig 10, 11"}
C7: {claim: "all errors combined: Ts 1 ms -> 0.1 ms cuts the SMC error about 10x; the continuous error stays", where: "Fig 12"}
# C8, C9 (Sec 11, real robot): the paper's numbers, read by `smvs reproduce --realtime`
# (smvs_cli/analysis/realtime.py). C8 is judged on the final error (max over the last
# final_window_s of the run); C9: the SMC with je inside smc_* over its full run, the continuous
# law with je running its full duration with both errors at least cont_growth_min times its
# errors without je (the paper: about 2x and 3x; its maxima cont_* are quoted beside ours).
C8: {claim: "real positioning: e_T < 5 mm, e_R < 0.002 rad with Ts = 0.1 s and noisy vision", where: "Sec 11.2",
     e_t_final_max_m: 0.005, e_r_final_max_rad: 0.002, final_window_s: 1.0}
C9: {claim: "real tracking with je = 0.3: SMC < 0.010 m, 0.020 rad; continuous up to 0.015 m, 0.047 rad", where: "Sec 11.3",
     je: 0.3, smc_e_t_max_m: 0.010, smc_e_r_max_rad: 0.020, cont_e_t_max_m: 0.015, cont_e_r_max_rad: 0.047,
     cont_growth_min: 1.5}
