"""Business rules of the service; functions take a Session and the caller commits."""
