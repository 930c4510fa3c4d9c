"""The algorithm of OCR-IRL as pure functions on numpy/scipy arrays.

One module per stage (`phase1`, `phase2`, `select`, `extend`, `evaluate`), plus what they use:
the domains (`four_rooms`), policy parametrisations (`policies`), points and aggregation operators
(`points`), option-critic and call-and-return rollouts (`option_critic`, `rollouts`), maximum
likelihood fits (`fit`) and RL solvers (`sarsa`). Nothing here imports typer, rich or h5py.
"""

__version__ = "0.1.0"
