"""Adaptive flights: ``flights.adaptive`` (the request's replan settings and join tolerance,
null for a flight of a fixed plan) and ``replans``, one row per replan tried in flight.

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("flights") as batch:
        batch.add_column(sa.Column("adaptive", sa.JSON, nullable=True))
    op.create_table(
        "replans",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("flight_id", sa.Integer, sa.ForeignKey("flights.id", ondelete="CASCADE"), nullable=False),
        sa.Column("seq", sa.Integer, nullable=False),
        sa.Column("reason", sa.String(20), nullable=False),
        sa.Column("accepted", sa.Boolean, nullable=False),
        sa.Column("join_time_s", sa.Float, nullable=True),
        sa.Column("record", sa.JSON, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_replans_flight_id", "replans", ["flight_id"])


def downgrade() -> None:
    op.drop_index("ix_replans_flight_id", table_name="replans")
    op.drop_table("replans")
    with op.batch_alter_table("flights") as batch:
        batch.drop_column("adaptive")
