"""Unit tests of the pure cores. This file's folder is on ``sys.path`` (pytest puts a conftest's
folder there), so the tests of every layer import the shared oracle of math.md §1 as
``from leg_oracle import leg_terms``."""
