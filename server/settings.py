"""Service settings: one pydantic-settings class, env prefix NERFSLAM_.

The defaults are the embedded mode: a SQLite database, a SQLite-backed Celery broker (kombu's SQLAlchemy
transport) and the artifact store, all under one data directory. Compose sets NERFSLAM_DATABASE_URL
(PostgreSQL) and NERFSLAM_BROKER_URL (Redis) instead.
"""

from __future__ import annotations

import secrets
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


# the worker kinds (docs/deploy.md): what a worker is, what a scenario or a submission may ask its runs to run on
Hardware = Literal["cpu", "cuda"]


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="NERFSLAM_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="root of the embedded database, broker, artifacts, datasets")
    database_url: str = Field("", description="SQLAlchemy URL; empty = SQLite file under data_dir")
    broker_url: str = Field("", description="Celery broker URL; empty = SQLite broker file under data_dir")
    artifact_dir: Path | None = Field(
        None, description="artifact root (with an artifact_store: the staging folder); default data_dir/artifacts"
    )
    artifact_store: str = Field(
        "", description="an fsspec URL the artifacts are kept in (s3://bucket/prefix, gs://...); empty: artifact_dir"
    )
    artifact_store_options: dict[str, Any] = Field(
        {}, description="keyword arguments of the store's fsspec filesystem (JSON), e.g. an S3 endpoint_url"
    )
    artifact_signed_url_s: int = Field(
        0,
        ge=0,
        le=7 * 86400,
        description="downloads redirect to a URL signed for this long where the store signs; 0: streamed",
    )
    generated_dataset_dir: Path | None = Field(None, description="synthetic scenes; default data_dir/datasets")
    scenarios_file: Path | None = Field(None, description="an extra scenario manifest merged over the shipped one")
    token_secret: str = Field("", description="HMAC key for API tokens; empty = a random key kept in data_dir")

    max_upload_mb: float = Field(200.0, gt=0, description="largest request body of an external submission")
    max_json_kb: float = Field(256.0, gt=0, description="largest JSON request body")
    max_decode_mb: int = Field(
        3072, ge=256, description="address space of the child process that decodes one uploaded mesh"
    )
    concurrent_writes: int = Field(
        1, ge=1, description="writes under /api one API process handles at once (the rest wait their turn)"
    )
    # a request body must arrive within body_grace_s plus 1 s per min_body_rate_kb_s KB, else 408 (docs/rest.md)
    body_grace_s: float = Field(10.0, gt=0, description="seconds any request body may take before its minimum rate")
    min_body_rate_kb_s: float = Field(32.0, gt=0, description="KB per second a request body must average past that")
    max_model_gb: float = Field(
        8.0, gt=0, description="largest field (with gradients and Adam moments) or mesh grid a submitted config may ask"
    )
    run_time_limit_s: int = Field(6 * 3600, gt=0, description="hard Celery time limit of one sequence of a run")
    heartbeat_s: float = Field(10.0, gt=0, description="how often a running worker extends its lease")
    lease_s: float = Field(60.0, gt=0, description="a running sequence whose lease is older than this is swept")
    max_claims: int = Field(3, ge=1, description="claims of one sequence before the sweeper fails it")
    sweep_interval_s: float = Field(15.0, gt=0, description="how often the API process runs the sweeper")
    requeue_after_s: float = Field(300.0, gt=0, description="re-send a queued sequence's message after this long")
    eval_samples: int = Field(200_000, ge=1000, description="surface samples per mesh for Acc/Comp (protocol: 200k)")
    # per-user limits (docs/rest.md, "Quotas and rate limits"); a user's own value overrides each; 0 = no limit
    max_active_runs: int = Field(10, ge=0, description="queued + running runs one user may have at once")
    max_runs_per_day: int = Field(100, ge=0, description="runs (submissions and reruns) one user may start in 24 h")
    max_writes_per_minute: int = Field(60, ge=0, description="write requests under /api one user may send a minute")
    default_visibility: Literal["public", "private", "anonymous"] = Field(
        "public", description="a submission's visibility when it names none"
    )
    public_url: str = Field("http://127.0.0.1:8000", description="base URL printed in messages and the demo")

    # hardware-aware queues (docs/deploy.md): a worker of kind K takes runs from the queue evaluation.K; without a
    # kind it takes the kindless queue `evaluation`, which is where the embedded mode sends and consumes runs
    worker_kind: Hardware | None = Field(
        None, description="this worker's hardware; it consumes evaluation.<kind>; empty: the queue `evaluation`"
    )
    worker_threads: int | None = Field(
        None, ge=1, le=1024, description="torch CPU threads of a worker's runs; empty: the cores it is given"
    )
    default_hardware: Hardware | None = Field(
        None,
        description="the worker kind of runs whose submission and scenario ask for none; empty: the kindless queue",
    )

    @field_validator("worker_kind", "worker_threads", "default_hardware", mode="before")
    @classmethod
    def _empty_is_unset(cls, value: object) -> object:
        # compose passes `${VAR:-}` through as an empty string
        return None if value == "" else value

    @model_validator(mode="after")
    def _lease_outlives_heartbeat(self) -> Settings:
        if self.lease_s <= 2 * self.heartbeat_s:
            raise ValueError(
                f"NERFSLAM_LEASE_S ({self.lease_s}) must exceed twice NERFSLAM_HEARTBEAT_S ({self.heartbeat_s}),"
                " or live workers get swept"
            )
        return self

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'nerfslam.sqlite').resolve()}"

    @property
    def resolved_broker_url(self) -> str:
        return self.broker_url or f"sqla+sqlite:///{(self.data_dir / 'broker.sqlite').resolve()}"

    @property
    def artifact_root(self) -> Path:
        return (self.artifact_dir or self.data_dir / "artifacts").resolve()

    @property
    def generated_root(self) -> Path:
        return (self.generated_dataset_dir or self.data_dir / "datasets").resolve()

    def secret_key(self) -> bytes:
        """The token HMAC key: NERFSLAM_TOKEN_SECRET, else a random key created once in data_dir."""
        if self.token_secret:
            return self.token_secret.encode()
        path = self.data_dir / "token_secret"
        if not path.exists():
            self.data_dir.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(secrets.token_hex(32))
            tmp.chmod(0o600)
            tmp.replace(path)  # atomic, so the API and the worker never read a half-written key
        return path.read_text().strip().encode()

    def ensure_dirs(self) -> None:
        """Create the data directory tree of the embedded mode."""
        for path in (self.data_dir, self.artifact_root, self.generated_root):
            path.mkdir(parents=True, exist_ok=True)
