"""ibc_policy: planned package of slots4robots (see the project issues); nothing public yet."""

__version__ = "0.1.0"
