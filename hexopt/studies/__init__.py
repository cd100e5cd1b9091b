"""The paper's experiments and the speed protocols built on the analysis layer."""
