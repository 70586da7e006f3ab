case: pair_without_idd_state
stage: measure
file: N_L.IMG
reason: IDD
