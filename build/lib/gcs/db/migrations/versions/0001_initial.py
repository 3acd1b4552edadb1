"""The schema as v1 created it with ``metadata.create_all`` (before migrations).

A database made by that code path is stamped at this revision and upgraded from here.

Revision ID: 0001
Revises:
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def _created() -> sa.Column:
    return sa.Column("created_at", sa.DateTime(timezone=True), nullable=False)


def _mission_fk() -> sa.Column:
    return sa.Column("mission_id", sa.Integer, sa.ForeignKey("missions.id", ondelete="CASCADE"),
                     nullable=False, index=True)


def upgrade() -> None:
    op.create_table(
        "missions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("body", sa.JSON, nullable=False),
        _created(),
    )
    op.create_table(
        "vehicles",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("url", sa.String(500), nullable=False),
        sa.Column("signing_key_hex", sa.String(64), nullable=True),
        _created(),
    )
    op.create_table(
        "flights",
        sa.Column("id", sa.Integer, primary_key=True),
        _mission_fk(),
        sa.Column("plan_id", sa.Integer, nullable=False),
        sa.Column("vehicle_id", sa.Integer, nullable=False, index=True),
        sa.Column("status", sa.String(20), nullable=False, index=True),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("progress", sa.Float, nullable=False),
        sa.Column("time_scale", sa.Float, nullable=False),
        sa.Column("report", sa.JSON, nullable=True),
        _created(),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer, primary_key=True),
        _mission_fk(),
        sa.Column("kind", sa.String(20), nullable=False),
        sa.Column("status", sa.String(20), nullable=False, index=True),
        sa.Column("progress", sa.Float, nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("request", sa.JSON, nullable=False),
        sa.Column("plan_id", sa.Integer, nullable=True),
        sa.Column("fly_vehicle_id", sa.Integer, nullable=True),
        sa.Column("options", sa.JSON, nullable=False),
        _created(),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "map_snapshots",
        sa.Column("id", sa.Integer, primary_key=True),
        _mission_fk(),
        sa.Column("scan_id", sa.Integer, nullable=True),
        sa.Column("time_s", sa.Float, nullable=True),
        sa.Column("body", sa.Text, nullable=False),
        _created(),
    )
    op.create_table(
        "plans",
        sa.Column("id", sa.Integer, primary_key=True),
        _mission_fk(),
        sa.Column("job_id", sa.Integer, nullable=True),
        sa.Column("planned_mission", sa.JSON, nullable=False),
        sa.Column("body", sa.JSON, nullable=False),
        sa.Column("objective", sa.Float, nullable=True),
        sa.Column("feasible", sa.Boolean, nullable=False),
        _created(),
    )
    op.create_table(
        "scans",
        sa.Column("id", sa.Integer, primary_key=True),
        _mission_fk(),
        sa.Column("time_s", sa.Float, nullable=False),
        sa.Column("position_m", sa.JSON, nullable=False),
        sa.Column("heading_deg", sa.Float, nullable=False),
        sa.Column("detections_m", sa.JSON, nullable=False),
        sa.Column("peak", sa.JSON, nullable=False),
        _created(),
    )


def downgrade() -> None:
    for table in ("scans", "plans", "map_snapshots", "jobs", "flights", "vehicles", "missions"):
        op.drop_table(table)
