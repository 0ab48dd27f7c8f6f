"""The robots: configuration, dynamics and tracking controllers, the uncertain initial
condition, and the settings dataclasses every layer validates with."""
