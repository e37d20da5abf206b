"""The papers' benchmark scenarios (`vservo bench scenarios`), installed as package data."""
