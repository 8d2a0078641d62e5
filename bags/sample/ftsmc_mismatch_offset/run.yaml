controller: ftsmc
case: mismatch_offset
time_mode: lockstep
duration: null
gait: builtin
overrides: {}
created: '2026-12-13T08:25:16'
