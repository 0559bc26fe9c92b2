"""BlockPush environments."""
