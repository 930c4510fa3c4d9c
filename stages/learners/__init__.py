"""What learns in or rolls out an environment: `sarsa` (tabular, vectorised over runs and
conditions), `fqi` (fitted Q iteration with extra-trees), `rollouts` (call-and-return execution and
the Demonstrations layout) and `contrasts` (which evaluation conditions are compared, from their
records). Nothing here knows a domain: a task is a protocol (`rollouts.TabularTask`)."""
