"""Scheduling and progress: score.priority and score.progress, baseline runs, worker beats

score.priority: 0 for participants' submissions, 1 for baselines and rescores (the house lane).
score.progress: the stage a running score's worker last reported.
baseline_run: one row per (benchmark, baseline, evaluator version), so a baseline is queued once.
worker_beat: workers' liveness, so /health can say when none is alive.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18 14:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0005'
down_revision: str | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('score', schema=None) as batch_op:
        batch_op.add_column(sa.Column('priority', sa.Integer(), nullable=False,
                                      server_default='0'))
        batch_op.add_column(sa.Column('progress', sa.JSON(), nullable=True))
    op.create_table(
        'baseline_run',
        sa.Column('id', sa.Integer(), primary_key=True),
        sa.Column('benchmark_id', sa.Integer(), sa.ForeignKey('benchmark.id'), nullable=False,
                  index=True),
        sa.Column('name', sa.String(100), nullable=False),
        sa.Column('evaluator_version', sa.String(100), nullable=False),
        sa.Column('state', sa.String(20), nullable=False),
        sa.Column('attempt', sa.Integer(), nullable=False, server_default='1'),
        sa.Column('progress', sa.JSON(), nullable=True),
        sa.Column('error', sa.Text(), nullable=True),
        sa.Column('enqueued_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('heartbeat_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
        sa.UniqueConstraint('benchmark_id', 'name', 'evaluator_version'),
    )
    op.create_table(
        'worker_beat',
        sa.Column('id', sa.Integer(), primary_key=True),
        sa.Column('hostname', sa.String(300), nullable=False, unique=True),
        sa.Column('queues', sa.String(300), nullable=False),
        sa.Column('pid', sa.Integer(), nullable=False),
        sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('seen_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('stopped_at', sa.DateTime(timezone=True), nullable=True),
    )


def downgrade() -> None:
    op.drop_table('worker_beat')
    op.drop_table('baseline_run')
    with op.batch_alter_table('score', schema=None) as batch_op:
        batch_op.drop_column('progress')
        batch_op.drop_column('priority')
