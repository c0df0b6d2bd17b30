"""One module per section of the demo report; each exposes ``section_<name>(report, ctx)``."""
