"""revoked sessions: sign-out ends a dashboard session on the server

Revision ID: 0002_revoked_sessions
Revises: 0001
Create Date: 2026-12-16 05:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.registry.models

revision = '0002_revoked_sessions'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('revoked_sessions',
    sa.Column('sid', sa.String(length=64), nullable=False),
    sa.Column('key_id', sa.String(length=40), nullable=False),
    sa.Column('revoked_at', service.registry.models.UTCDateTime(timezone=True), nullable=False),
    sa.Column('expires_at', service.registry.models.UTCDateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('sid')
    )
    with op.batch_alter_table('revoked_sessions', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_revoked_sessions_expires_at'), ['expires_at'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('revoked_sessions', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_revoked_sessions_expires_at'))
    op.drop_table('revoked_sessions')
