"""The paper's method, domain-free, one module a section of the SPEC: `points` (2), `policies` and
`derivatives` (policy classes), `fit` and `expert` (the expert's parametrisation, 3), `phase1` and
`row_space` (3), `reduced`, `chain_lu` and `complement` (the reduced path, 8), `phase2` (4),
`select` (5), `extend` and `support` (6). `phase1_stage`, `phase2_stage`, `select_stage` and
`extend_stage` glue them into the stages every domain runs: arrays in, (arrays, info) out."""
