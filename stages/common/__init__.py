"""Small pieces every layer shares: `errors` (UserError), `arrays` (Arrays, Progress, sparse
storage, touched_zeros), `parallel` (local processes and Dask), `report` (the statistics of a
comparison) and `epic` (EPIC distances between rewards)."""
