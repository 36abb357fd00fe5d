"""Protocol ids up to 400 characters: featbench-2 ids are longer than 100

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18 14:05:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0006'
down_revision: str | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = ("benchmark", "score")


def upgrade() -> None:
    for table in TABLES:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.alter_column("protocol", existing_type=sa.String(100),
                                  type_=sa.String(400), existing_nullable=False)


def downgrade() -> None:
    for table in TABLES:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.alter_column("protocol", existing_type=sa.String(400),
                                  type_=sa.String(100), existing_nullable=False)
