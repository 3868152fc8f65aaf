"""worker state: per pool process, whether its models are loaded (warm) and which

Revision ID: 0003_worker_state
Revises: 0002_revoked_sessions
Create Date: 2026-12-17 05:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0003_worker_state'
down_revision = '0002_revoked_sessions'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('workers', schema=None) as batch_op:
        batch_op.add_column(sa.Column('state', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('workers', schema=None) as batch_op:
        batch_op.drop_column('state')
