"""What the tests' figure processes import at their start (tests/test_figures.py): a
module no test imports itself, so that a FigureProcess given it always starts."""
