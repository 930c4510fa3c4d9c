"""The algorithm of OCR-IRL as pure functions on numpy/scipy arrays.

One module per stage (`phase1`, `phase2`, `select`, `extend`), plus what they use: the domains
(`four_rooms`, `car_on_hill` with `car_experts` and `car_demos`), policy parametrisations
(`policies`), points and aggregation operators (`points`), option-critic and call-and-return
rollouts (`option_critic`, `rollouts`), maximum likelihood fits (`fit`, `expert`), RL solvers
(`sarsa`, `fqi`), baselines (`baselines`), the reduced-path kernel (`reduced`), report statistics
(`report`) and process parallelism (`parallel`); `pipeline`, `pipeline_car` and
`pipeline_baselines` glue them into stages, and `domains` says per domain which of them each
stage runs (the registry the command line dispatches through). Nothing here imports typer,
rich or h5py.
"""

__version__ = "0.2.0"
