"""The message bus: LCM behind a small typed interface, injected into every process."""

from cellctl.bus.bus import Bus, Subscription

__all__ = ["Bus", "Subscription"]
