"""RailSight core library: railway world, datasets, local detector, metrics. No Streamlit here."""

__version__ = "0.1.0"
