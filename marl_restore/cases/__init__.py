"""Offline tools that write the committed restoration cases (``feeders/*.yaml``)."""
