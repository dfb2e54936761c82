# BELBIC-SMC as the dissertation prints eq. 65-68 (BelbicGains.as_printed(); tested equal), for
# `emrm sweep --include` or `emrm simulate`-style overrides: the default is the corrected
# reading 12 of docs/controllers.md.
control:
  belbic_smc: {sensory_input: difference, integrand: si_mo, initial_amygdala_weight: 0.0,
               weight_bound: 100.0, orbitofrontal_bound: 100.0}
