"""Four rooms (paper section 7.1): `world` (the grid, its dynamics and rewards), `option_critic`
(the expert's options), `stages` (the expert's demonstrations and the SARSA evaluation),
`baselines` (ME-IRL, LPAL and CR-IRL on it), `claims` (the paper's claims for the reproduction
report) and `domain` (FOUR_ROOMS, the registered Domain)."""
