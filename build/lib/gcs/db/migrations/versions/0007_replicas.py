"""Several service replicas on one database: who runs, who holds which vehicle, what changed.

- ``replicas``: one row per running ``gcs serve`` (its id, the process that runs it, the
  address other replicas forward vehicle requests to, its heartbeat ``seen_at``);
- ``vehicle_leases``: the replica that holds each vehicle's link, until ``expires_at``
  (renewed by its holder; another replica takes an expired lease and reconnects);
- ``table_generations``: a counter per table, raised in the transaction of every write,
  so the read cache of any replica can tell whether a table changed (docs/replicas.md);
- ``jobs.replica_id`` / ``flights.replica_id``: the replica that runs the job or flight, so a
  replica's start-up (or its death) interrupts only its own work.

Revision ID: 0007
Revises: 0005 (the lead re-chains it at merge)
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

# The tables whose writes the read cache follows, and "*" (a delete: cascades anywhere).
GENERATION_NAMES = ("*", "missions", "plans", "jobs", "vehicles", "flights", "replans", "scans",
                    "map_snapshots", "credentials", "audit", "replicas", "vehicle_leases")


def upgrade() -> None:
    op.create_table(
        "replicas",
        sa.Column("id", sa.String(200), primary_key=True),
        sa.Column("instance", sa.String(300), nullable=False),
        sa.Column("address", sa.String(500), nullable=True),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("seen_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "vehicle_leases",
        sa.Column("vehicle_id", sa.Integer, sa.ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("replica_id", sa.String(200), nullable=False, index=True),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
    )
    generations = op.create_table(
        "table_generations",
        sa.Column("name", sa.String(100), primary_key=True),
        sa.Column("gen", sa.BigInteger, nullable=False, server_default="0"),
    )
    op.bulk_insert(generations, [{"name": name, "gen": 0} for name in GENERATION_NAMES])
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("replica_id", sa.String(200), nullable=True))
    with op.batch_alter_table("flights") as batch:
        batch.add_column(sa.Column("replica_id", sa.String(200), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("flights") as batch:
        batch.drop_column("replica_id")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("replica_id")
    op.drop_table("table_generations")
    op.drop_table("vehicle_leases")
    op.drop_table("replicas")
