#!/usr/bin/env bash
# Makes sure PostgreSQL (127.0.0.1:5432, database `test`) and Redis (127.0.0.1:6379) answer.
# Where they already run (this machine, CI) nothing is touched; on a fresh machine the Debian packages are
# installed and started. Under CI=true nothing is installed: a missing service fails loudly.
set -euo pipefail
port_open() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }

need_pg=0; need_redis=0
port_open 5432 || need_pg=1
port_open 6379 || need_redis=1
if [ $need_pg = 0 ] && [ $need_redis = 0 ]; then exit 0; fi

if [ "${CI:-}" = "true" ]; then
  [ $need_pg = 1 ] && echo "FATAL: PostgreSQL is not listening on 127.0.0.1:5432" >&2
  [ $need_redis = 1 ] && echo "FATAL: Redis is not listening on 127.0.0.1:6379" >&2
  exit 1
fi

if [ $need_pg = 1 ]; then
  command -v pg_ctlcluster >/dev/null || bash "$(dirname "$0")/system-deps.sh" postgresql
  ver=$(ls /etc/postgresql | sort -V | tail -n1)
  hba=/etc/postgresql/$ver/main/pg_hba.conf
  # loopback trust, as on the CI machines
  grep -q '^host all all 127.0.0.1/32 trust' "$hba" || sed -i '1i host all all 127.0.0.1/32 trust' "$hba"
  pg_ctlcluster --skip-systemctl-redirect "$ver" main start || pg_ctlcluster --skip-systemctl-redirect "$ver" main reload
  for _ in $(seq 30); do port_open 5432 && break; sleep 1; done
  su postgres -c "psql -tAc \"SELECT 1 FROM pg_database WHERE datname='test'\"" | grep -q 1 \
    || su postgres -c "createdb test"
  su postgres -c "psql -tAc \"SELECT 1 FROM pg_roles WHERE rolname='root'\"" | grep -q 1 \
    || su postgres -c "createuser --superuser root"
fi
if [ $need_redis = 1 ]; then
  command -v redis-server >/dev/null || bash "$(dirname "$0")/system-deps.sh" redis-server
  redis-server --daemonize yes --bind 127.0.0.1 --port 6379 --save "" --appendonly no
  for _ in $(seq 30); do port_open 6379 && break; sleep 1; done
fi
port_open 5432 && port_open 6379 || { echo "FATAL: could not start PostgreSQL/Redis" >&2; exit 1; }
