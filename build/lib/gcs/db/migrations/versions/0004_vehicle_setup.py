"""What a flight changed on its vehicle: ``flights.vehicle_setup`` (limits raised and the
offboard-loss failsafe set for the flight; null when nothing was changed).

Revision ID: 0004
Revises: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("flights") as batch:
        batch.add_column(sa.Column("vehicle_setup", sa.JSON, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("flights") as batch:
        batch.drop_column("vehicle_setup")
