"""Demonstrations a user imports (`ocrirl demos import`): `tabular` (integer states) and
`continuous` (float-vector states), each with its evaluation on a gymnasium environment
(`tabular_env`, `continuous_env`)."""
