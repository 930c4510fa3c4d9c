"""The algorithm of OCR-IRL as pure functions on numpy/scipy arrays, in layers whose imports only
run down (docs/architecture.md; tests/stages/test_layers.py):

- `common`: errors, array helpers, parallelism, the report's statistics, EPIC;
- `learners`: SARSA, fitted Q iteration, rollouts and the contrasts between evaluation conditions;
- `method`: the paper, domain-free, one module a section of the SPEC, and each stage's glue;
- `baselines`: ME-IRL and LPAL;
- `domains`: the `Domain` interface, the registry the command line dispatches through, the
  gymnasium glue, and one folder per domain (`four_rooms`, `car_on_hill`, `imported`).

Nothing here imports typer, rich or h5py.
"""

__version__ = "0.2.0"
