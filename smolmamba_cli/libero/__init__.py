"""LIBERO as every stage sees it: the benchmark registry and its tasks (suites.py), and the simulator's
environments with their policy inputs (env.py). The bottom stage: it imports no other stage, so the
dataset recorder, the sweep, the store's CSV import and the statistics all read one catalog."""
