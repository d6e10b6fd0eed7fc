#!/usr/bin/env bash
# docs/cluster.md's two machines, drilled on one Linux host (`make drill-two-hosts`; root).
#
# Machine B is a network namespace of this host with its own address, its own /tmp and
# its own home (so its own ~/.ray), joined to machine A (this host's own namespace) by a
# virtual Ethernet link. Each side's firewall lets through only the ports docs/cluster.md
# lists, and records the ports it turned away. Then, as the docs say: a token made on A
# and copied to B, `ray start --head` on A, `ray start --address` on B (first once without
# the token, which must fail), `vfs serve --cluster` joining from A, and bench/two_hosts.py
# running the runway piece over both (equality, hops, bytes on the link, a worker killed).
# What B shares with A: the kernel, the CPUs, the files outside /tmp and the home (as two
# machines with the same checkout would share the checkout and nothing else).
#
#     bench/two_hosts.sh [two_hosts.py's options]   # needs: root, iproute2, nftables, the .venv
set -euo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd)
BIN=$REPO/.venv/bin
NS=vfs-hostb
A_IP=10.77.0.1
B_IP=10.77.0.2
# The ports of docs/cluster.md: GCS, raylet, object manager, workers, the data channel.
RAY_PORTS=(--node-manager-port 6380 --object-manager-port 6381 --min-worker-port 10002 --max-worker-port 10100)
OPEN="6379, 6380, 6381, 10002-10100, 20000-20999"
B_ROOT=/tmp/vfs-hostb   # B's /tmp lives here on A's disk (B's own view of it is private)

say() { printf '\n== %s\n' "$*"; }
die() { echo "two_hosts: $*" >&2; exit 2; }

[ "$(id -u)" = 0 ] || die "run as root: it makes a network namespace and firewall rules"
command -v ip >/dev/null || die "iproute2 missing: apt-get install iproute2"
command -v nft >/dev/null || die "nftables missing: apt-get install nftables"
[ -x "$BIN/ray" ] || die "no Ray in $BIN: make install first"

cleanup() {
    set +e
    "$BIN/ray" stop --force >/dev/null 2>&1   # one process table: this stops both machines' Ray
    nft delete table inet vfsdrill 2>/dev/null
    ip netns del "$NS" 2>/dev/null
    ip link del vfs-a 2>/dev/null
    rm -rf "$B_ROOT"
    [ -n "${SERVE_PID:-}" ] && kill "$SERVE_PID" 2>/dev/null
}
trap cleanup EXIT
cleanup
set -e

# on_b CMD...: run CMD on machine B (its namespace, its /tmp, its home).
on_b() {
    ip netns exec "$NS" unshare --mount --propagation private \
        env HOME=/tmp/home RAY_TMP="$B_ROOT" bash -c 'mount --bind "$RAY_TMP" /tmp && mkdir -p "$HOME" && cd / && exec "$@"' _ "$@"
}

say "machine B: namespace $NS at $B_IP, linked to A at $A_IP"
mkdir -p "$B_ROOT"
ip netns add "$NS"
ip link add vfs-a type veth peer name vfs-b
ip link set vfs-b netns "$NS"
ip addr add "$A_IP/24" dev vfs-a && ip link set vfs-a up
ip netns exec "$NS" ip addr add "$B_IP/24" dev vfs-b
ip netns exec "$NS" ip link set vfs-b up
ip netns exec "$NS" ip link set lo up

say "firewalls: only the ports of docs/cluster.md ($OPEN) between A and B"
nft -f - <<EOF
table inet vfsdrill {
  set turned_away { type inet_service; flags dynamic; }
  chain input {
    type filter hook input priority 0; policy accept;
    iifname "vfs-a" ct state established,related accept
    iifname "vfs-a" tcp dport { $OPEN } accept
    iifname "vfs-a" tcp flags syn add @turned_away { tcp dport }
    iifname "vfs-a" drop
  }
}
EOF
ip netns exec "$NS" nft -f - <<EOF
table inet vfsdrill {
  set turned_away { type inet_service; flags dynamic; }
  chain input {
    type filter hook input priority 0; policy drop;
    iif lo accept
    ct state established,related accept
    tcp dport { $OPEN } accept
    tcp flags syn add @turned_away { tcp dport }
  }
}
EOF

say "the firewalls work: a port off the list (19999) is turned away both ways"
probe() {  # probe NS_CMD HOST: listen on HOST:19999 on one side, connect from the other
    local listen_side=$1 host=$2 connect_side=$3
    $listen_side "$BIN/python" -c "import socket,time; s=socket.create_server(('$host', 19999)); time.sleep(4)" &
    local lp=$!
    sleep 1
    if $connect_side "$BIN/python" -c "import socket; socket.create_connection(('$host', 19999), timeout=2)" 2>/dev/null; then
        kill $lp; die "a connection to $host:19999 got through the firewall"
    fi
    wait $lp || true
}
probe "" "$A_IP" "ip netns exec $NS"
probe "ip netns exec $NS" "$B_IP" ""
nft list set inet vfsdrill turned_away | grep -q 19999 || die "A's firewall did not record the probe"
ip netns exec "$NS" nft list set inet vfsdrill turned_away | grep -q 19999 || die "B's firewall did not record the probe"
echo "turned away and recorded on both sides; the sets are emptied for the drill"
nft flush set inet vfsdrill turned_away
ip netns exec "$NS" nft flush set inet vfsdrill turned_away

say "A: a token (ray get-auth-token --generate), the head node (ray start --head)"
"$BIN/ray" get-auth-token --generate >/dev/null
"$BIN/ray" start --head --node-ip-address "$A_IP" --port 6379 --num-cpus 1 \
    --resources '{"stage-left": 1}' "${RAY_PORTS[@]}" --disable-usage-stats

say "B without the token: must be refused"
if on_b timeout 60 "$BIN/ray" start --address "$A_IP:6379" --node-ip-address "$B_IP" --num-cpus 1 \
    --resources '{"stage-right": 1}' "${RAY_PORTS[@]}" --disable-usage-stats >"$B_ROOT/no-token.log" 2>&1; then
    die "B joined without the token (see $B_ROOT/no-token.log)"
fi
echo "refused, as it should be: $(grep -im1 -e token -e auth "$B_ROOT/no-token.log" || tail -1 "$B_ROOT/no-token.log")"
# (no `ray stop` here: B shares A's process table, and it would stop A's head too)

say "B: the token copied to ~/.ray/auth_token, then ray start --address"
mkdir -p "$B_ROOT/home/.ray" && cp ~/.ray/auth_token "$B_ROOT/home/.ray/auth_token"
on_b "$BIN/ray" start --address "$A_IP:6379" --node-ip-address "$B_IP" --num-cpus 1 \
    --resources '{"stage-right": 1}' "${RAY_PORTS[@]}" --disable-usage-stats

say "A: vfs serve --cluster $A_IP:6379 joins the cluster"
SERVE_LOG=$(mktemp)
VFS_DATA_DIR=$(mktemp -d) VFS_PORT=18000 VFS_VIEWER_PORT=18080 "$BIN/vfs" serve --cluster "$A_IP:6379" >"$SERVE_LOG" 2>&1 &
SERVE_PID=$!
# It joins the cluster before it listens: an HTTP answer (any, the API wants its token) says it joined.
answer() { curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:18000/api/profiles" 2>/dev/null || true; }
for _ in $(seq 120); do
    [ "$(answer)" != 000 ] && break
    kill -0 "$SERVE_PID" 2>/dev/null || { cat "$SERVE_LOG"; die "vfs serve --cluster stopped"; }
    sleep 1
done
[ "$(answer)" != 000 ] || { cat "$SERVE_LOG"; die "vfs serve did not answer"; }
echo "vfs serve joined the cluster and answers on :18000 (HTTP $(answer))"
grep -i -m3 -e cluster -e ray "$SERVE_LOG" || true
kill "$SERVE_PID"; SERVE_PID=

say "A: the runway piece over both machines (bench/two_hosts.py)"
status=0
"$BIN/python" "$REPO/bench/two_hosts.py" --address "$A_IP:6379" --link vfs-a "$@" || status=$?

say "ports the firewalls turned away (none: the docs' list is enough)"
echo "A: $(nft list set inet vfsdrill turned_away | tr -d '\n' | grep -o 'elements = {[^}]*}' || echo none)"
echo "B: $(ip netns exec "$NS" nft list set inet vfsdrill turned_away | tr -d '\n' | grep -o 'elements = {[^}]*}' || echo none)"
exit "$status"
