case: eyes_motion_counters_differ
stage: pair
file: M_L.IMG
reason: IDD motion counter
