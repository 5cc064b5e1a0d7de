"""Visualisation: Meshcat recordings, Graphviz pictures of diagrams, matplotlib plots."""
