"""Celery worker: a thin adapter running evaluation code for the service."""
