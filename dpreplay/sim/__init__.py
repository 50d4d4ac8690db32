"""Simulation: the 6-DOF plant with ocean current, a pilot, and TOGSNAV sensor models."""
