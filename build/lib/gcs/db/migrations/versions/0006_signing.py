"""MAVLink signing keys leave the database: ``vehicles.signing_fingerprint`` (8 hex digits that
tell keys apart; non-null means the vehicle's link is signed). The key itself lives in an
owner-only file under the service's data directory (gcs/api/fleet/keys.py); a key still in the
legacy ``signing_key_hex`` column is moved to its file, and the column cleared, when the
service starts (a migration does not know the data directory).

Revision ID: 0006
Revises: 0005
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("vehicles") as batch:
        batch.add_column(sa.Column("signing_fingerprint", sa.String(8), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("vehicles") as batch:
        batch.drop_column("signing_fingerprint")
