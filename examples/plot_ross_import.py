"""
A model brought from ROSS
=========================

A rotor saved by ROSS's ``Rotor.save`` (here ROSS's ``rotor_example`` with isotropic
bearings, kept in the test data) read without ROSS installed, and its Campbell
diagram. The same from the command line:
``ambopt import-ross rotor.toml --out model.toml``.
"""

from pathlib import Path

from ambopt.interop import from_ross

here = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
path = here.parent / "tests" / "data" / "ross" / "rotor_example_iso.toml"
model, notes = from_ross(path)  # notes: what the import changed (none here)
print(model.n_nodes, "nodes;", len(model.passive_bearings), "bearings")
system = model.assemble()
system.campbell(range(0, 10001, 250), n_modes=8).plot()
