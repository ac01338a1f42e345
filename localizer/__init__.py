"""The localizers (the seed model and its baselines) — built by the localizer issue."""
