"""Example tasks of one's own, runnable with `env.id=examples.<module>:<Name>`."""
