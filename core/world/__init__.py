"""The embedded railway world: procedural scenes with exact rail masks, obstacles and negatives."""
