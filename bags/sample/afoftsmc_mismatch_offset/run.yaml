controller: afoftsmc
case: mismatch_offset
time_mode: lockstep
duration: null
gait: builtin
overrides: {}
created: '2026-12-13T08:24:55'
