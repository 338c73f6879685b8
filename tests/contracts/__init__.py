"""Contract suites: one per device interface, run against every implementation.

Each suite takes its devices from a factory fixture parametrised over the
implementations (the simulated ones now; real drivers add theirs, with fakes
of their ports, to the same lists)."""
