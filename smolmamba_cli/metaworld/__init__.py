"""Meta-World as every stage sees it, beside LIBERO: its suites by difficulty (suites.py) and lerobot's
`MetaworldEnv` with its policy inputs (env.py). It reuses libero's task key and batch helpers, so it sits
just above libero and imports no other stage."""
