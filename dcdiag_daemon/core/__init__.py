"""The pure core of dcdiag: model, measuring system, criterion, decision, simulator.

Nothing in this package touches a bus, a clock, a terminal or a file; it
imports numpy and the standard library only, so that a reader can check it
against the paper line by line and a test can check its imports.
"""
