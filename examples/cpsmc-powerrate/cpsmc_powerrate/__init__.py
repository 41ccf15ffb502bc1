"""A cpsmc controller plug-in: the power-rate reaching law (laws.py)."""
