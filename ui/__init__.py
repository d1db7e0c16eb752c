"""The Streamlit layer between pages and core: session state, caches and widget groups."""
