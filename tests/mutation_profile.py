"""A pytest plugin for ``make mutate`` (``-p tests.mutation_profile``): hypothesis with no
deadline (mutmut's trampolines and a loaded machine slow every call) and derandomised,
so that a mutant is killed or survives the same way on every run."""

from hypothesis import settings

settings.register_profile("mutation", deadline=None, derandomize=True, database=None)
settings.load_profile("mutation")
