"""What is kept: model.json and the result files (atomic writes), and the assessment history
(SQLite or PostgreSQL: schema, migrations, trends, the fleet, the outbox)."""
