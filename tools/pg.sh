#!/usr/bin/env bash
# A throw-away PostgreSQL server for checkup's tests and for trying multi-machine tuning on one
# machine: its own data folder, its own port and Unix socket folder, trust authentication on
# 127.0.0.1 only.
#
#   tools/pg.sh start   # initdb when needed, start, create database checkup_test; prints its URL
#   tools/pg.sh url     # the URL (postgres://checkup@127.0.0.1:PORT/checkup_test)
#   tools/pg.sh stop    # fast shutdown (committed work is kept)
#   tools/pg.sh kill    # SIGKILL the server processes, as a crash would (committed work is kept)
#   tools/pg.sh wipe    # stop and delete the data folder
#
# CHECKUP_PG_PORT (default 54329) and CHECKUP_PG_DIR (default /tmp/checkup-pg-PORT) choose the
# instance, so several can run side by side. PostgreSQL refuses to run as root: run as root, the
# script creates (once) and uses the system user `checkup-pg`; as anyone else it runs as you.
# Needs the server binaries (Debian: apt-get install postgresql).
set -euo pipefail

port=${CHECKUP_PG_PORT:-54329}
dir=${CHECKUP_PG_DIR:-/tmp/checkup-pg-$port}
db=checkup_test
url="postgres://checkup@127.0.0.1:$port/$db"

bindir() {
    if command -v pg_config >/dev/null && [ -x "$(pg_config --bindir)/pg_ctl" ]; then
        pg_config --bindir
        return
    fi
    local newest
    newest=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)
    if [ -n "$newest" ] && [ -x "$newest/pg_ctl" ]; then
        echo "$newest"
    elif command -v pg_ctl >/dev/null; then
        dirname "$(command -v pg_ctl)"
    else
        echo "pg.sh: no PostgreSQL server binaries (pg_ctl); install the postgresql package" >&2
        exit 2
    fi
}

# Runs a command as the server's user.
as_pg() {
    if [ "$(id -u)" -eq 0 ]; then
        runuser -u checkup-pg -- "$@"
    else
        "$@"
    fi
}

ensure_user() {
    if [ "$(id -u)" -eq 0 ] && ! id checkup-pg >/dev/null 2>&1; then
        useradd --system --no-create-home --shell /usr/sbin/nologin checkup-pg
    fi
}

start() {
    local bin
    bin=$(bindir)
    ensure_user
    mkdir -p "$dir"
    [ "$(id -u)" -eq 0 ] && chown checkup-pg "$dir"
    chmod 700 "$dir"
    if [ ! -f "$dir/data/PG_VERSION" ]; then
        as_pg "$bin/initdb" -D "$dir/data" -U checkup --auth=trust --encoding=UTF8 --no-instructions \
            >"$dir/initdb.log" 2>&1 || { cat "$dir/initdb.log" >&2; exit 2; }
    fi
    as_pg mkdir -p "$dir/sock"
    if ! as_pg "$bin/pg_ctl" -D "$dir/data" status >/dev/null 2>&1; then
        # A SIGKILLed server leaves postmaster.pid behind; pg_ctl start copes with a stale one.
        as_pg "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
            -o "-p $port -k $dir/sock -c listen_addresses=127.0.0.1" start >/dev/null ||
            { tail -n 20 "$dir/server.log" >&2; exit 2; }
    fi
    if ! as_pg "$bin/psql" -h 127.0.0.1 -p "$port" -U checkup -d postgres -tAc \
        "SELECT 1 FROM pg_database WHERE datname = '$db'" | grep -q 1; then
        as_pg "$bin/psql" -h 127.0.0.1 -p "$port" -U checkup -d postgres -qc "CREATE DATABASE $db" >/dev/null
    fi
    echo "$url"
}

stop() {
    local bin
    bin=$(bindir)
    if [ -f "$dir/data/PG_VERSION" ] && as_pg "$bin/pg_ctl" -D "$dir/data" status >/dev/null 2>&1; then
        as_pg "$bin/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null
    fi
}

kill_server() {
    local pid children
    [ -f "$dir/data/postmaster.pid" ] || return 0
    pid=$(head -n 1 "$dir/data/postmaster.pid")
    # The postmaster and its children (backends, writer, checkpointer) all at once, like a crash.
    children=$(ps -o pid= --ppid "$pid" || true)
    kill -KILL "$pid" 2>/dev/null || true
    for child in $children; do kill -KILL "$child" 2>/dev/null || true; done
    while kill -0 "$pid" 2>/dev/null; do sleep 0.05; done
}

case "${1:-}" in
    start) start ;;
    url) echo "$url" ;;
    stop) stop ;;
    kill) kill_server ;;
    wipe) stop; rm -rf "$dir" ;;
    *) echo "usage: tools/pg.sh start|url|stop|kill|wipe" >&2; exit 2 ;;
esac
