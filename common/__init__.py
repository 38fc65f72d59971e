"""Shared configuration loading and the vehicle parameters (no transport, no physics)."""
