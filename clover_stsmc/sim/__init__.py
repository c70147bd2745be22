"""The paper's simulation on the translational model (24), for reproduction and comparison."""
