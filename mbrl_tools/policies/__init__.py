"""Policies: behaviour policies for collection, Gaussian policy/proposal networks."""
