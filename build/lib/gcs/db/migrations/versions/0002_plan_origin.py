"""Versioned plans: each plan says where it came from.

``plans.origin`` is ``plan`` (the mission's own plan job) or ``replan`` (planned from a
vehicle's state mid-mission), ``plans.vehicle_id`` the vehicle a replan was made for;
``jobs.vehicle_id`` the vehicle a replan job plans for (``fly_vehicle_id`` is only set
when it also flies the result). Plans that replan jobs stored before this revision are
marked ``replan`` with the vehicle their job flew, when it said.

Revision ID: 0002
Revises: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("plans") as batch:
        batch.add_column(sa.Column("origin", sa.String(10), nullable=False, server_default="plan"))
        batch.add_column(sa.Column("vehicle_id", sa.Integer, nullable=True))
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("vehicle_id", sa.Integer, nullable=True))
    plans = sa.table("plans", sa.column("job_id", sa.Integer), sa.column("origin", sa.String),
                     sa.column("vehicle_id", sa.Integer))
    jobs = sa.table("jobs", sa.column("id", sa.Integer), sa.column("kind", sa.String),
                    sa.column("fly_vehicle_id", sa.Integer), sa.column("vehicle_id", sa.Integer))
    op.execute(jobs.update().where(jobs.c.kind == "replan").values(vehicle_id=jobs.c.fly_vehicle_id))
    replan_job = sa.select(jobs.c.id).where(jobs.c.kind == "replan")
    job_vehicle = (sa.select(jobs.c.fly_vehicle_id).where(jobs.c.id == plans.c.job_id)
                   .scalar_subquery())
    op.execute(plans.update().where(plans.c.job_id.in_(replan_job))
               .values(origin="replan", vehicle_id=job_vehicle))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("vehicle_id")
    with op.batch_alter_table("plans") as batch:
        batch.drop_column("vehicle_id")
        batch.drop_column("origin")
