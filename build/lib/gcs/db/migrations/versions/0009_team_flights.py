"""Team flights: one request flying a team plan on several vehicles; flights name their team flight.

Revision ID: 0009
Revises: 0008
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "team_flights",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("mission_id", sa.Integer, sa.ForeignKey("missions.id", ondelete="CASCADE"), nullable=False),
        sa.Column("plan_id", sa.Integer, nullable=False),
        sa.Column("members", sa.JSON, nullable=False),
        sa.Column("policy", sa.String(10), nullable=False),
        sa.Column("time_scale", sa.Float, nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_team_flights_mission_id", "team_flights", ["mission_id"])
    with op.batch_alter_table("flights") as batch:
        batch.add_column(sa.Column("team_flight_id", sa.Integer, nullable=True))
        batch.add_column(sa.Column("team_member", sa.String(200), nullable=True))
        batch.create_index("ix_flights_team_flight_id", ["team_flight_id"])


def downgrade() -> None:
    with op.batch_alter_table("flights") as batch:
        batch.drop_index("ix_flights_team_flight_id")
        batch.drop_column("team_member")
        batch.drop_column("team_flight_id")
    op.drop_index("ix_team_flights_mission_id", table_name="team_flights")
    op.drop_table("team_flights")
