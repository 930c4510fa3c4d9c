"""Car on the hill (paper section 7.2): `dynamics` (the physics), `experts` (the two options' FQI
experts), `demos` (noisy demonstrations and the fitted Gaussian RBF expert), `stages` (its
demonstrations, Phase 1 and extension on car's scales), `evaluate` (FQI against the original
reward, the expert and BC), `claims` (the paper's claims for the reproduction report) and
`domain` (CAR_ON_HILL, the registered Domain)."""
