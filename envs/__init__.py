"""Scenario families: each module registers its scenarios and gymnasium ids at import."""
