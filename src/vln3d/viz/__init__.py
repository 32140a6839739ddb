"""Pictures and exports of artifacts (PNG, PLY); imported only when asked for."""
