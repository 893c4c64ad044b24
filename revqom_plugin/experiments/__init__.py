"""The synthetic benchmark on top of everything else: demo, sweep, comparison tables and figures.

Nothing else in the package imports this room (checked by ``lint-imports``).
"""
