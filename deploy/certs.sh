#!/usr/bin/env bash
# Certificates and Zenoh configs of one swarm's secure deployment (mutual TLS + access control).
#
#   deploy/certs.sh SWARM OUTDIR [--agents N] [NAME...]
#
# Writes into OUTDIR (created; existing keys are kept, so re-running adds names):
#   ca.pem ca.key                 the swarm's own CA (one per swarm: another swarm's CA is refused)
#   router.pem router.key         CN router.SWARM.poricov — every router of the swarm
#   agent.pem agent.key           CN agent.SWARM.poricov  — a shared certificate: any agent and
#                                 the supervisor, every key of the swarm
#   NAME.pem NAME.key             CN NAME.SWARM.poricov for each extra NAME (e.g. "guest": a
#                                 certificate the TLS layer accepts but the ACL does not list)
#   router.json5                  a router: tls listen, mTLS, access control for poricov/SWARM/**
#   agent.json5                   an agent/supervisor: Zenoh client over tls to the router
#   NAME.json5                    the same client with NAME's certificate
# With --agents N (or PORICOV_AGENTS=N), per-agent certificates as well:
#   agent-I.pem agent-I.key agent-I.json5   CN agent-I.SWARM.poricov for I = 1..N: the ACL lets
#                                 agent I read the whole swarm but write only its own keys
#                                 (agent/I/**, metrics/I, its token alive/I) and the shared ones
#                                 (ring, patch/**)
#   supervisor.pem supervisor.key supervisor.json5   CN supervisor.SWARM.poricov: every key
# Environment: PORICOV_ROUTER_LISTEN (default tls/127.0.0.1:7447) and PORICOV_ROUTER_CONNECT
# (router endpoints, comma-separated, the routers of other hosts; default none);
# PORICOV_SAN extra subjectAltNames for the router certificate, e.g. "DNS:host1,IP:10.0.0.1"
# (localhost and 127.0.0.1 are always there); PORICOV_DAYS validity (default 825).
# Needs only openssl. The private keys are 0600; ship OUTDIR's ca.pem + the host's pair only.
set -euo pipefail

if [ $# -lt 2 ]; then
  sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
SWARM=$1
OUT=$2
shift 2
AGENTS=${PORICOV_AGENTS:-0}
if [ "${1:-}" = "--agents" ]; then
  AGENTS=${2:-}
  shift 2 || { echo "error: --agents needs a count" >&2; exit 2; }
fi
if ! [[ "$AGENTS" =~ ^[0-9]{1,4}$ ]]; then
  echo "error: --agents '$AGENTS' must be a number of agents (0-9999)" >&2
  exit 2
fi
if ! [[ "$SWARM" =~ ^[A-Za-z0-9_-]{1,64}$ ]]; then
  echo "error: swarm id '$SWARM' must be 1-64 characters of [A-Za-z0-9_-]" >&2
  exit 2
fi
DAYS=${PORICOV_DAYS:-825}
LISTEN=${PORICOV_ROUTER_LISTEN:-tls/127.0.0.1:7447}
CONNECT=${PORICOV_ROUTER_CONNECT:-}
SAN="DNS:localhost,IP:127.0.0.1${PORICOV_SAN:+,$PORICOV_SAN}"
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
umask 077

if [ ! -f "$OUT/ca.key" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$DAYS" \
    -keyout "$OUT/ca.key" -out "$OUT/ca.pem" -subj "/O=Poricov/CN=Poricov swarm $SWARM CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

issue() {  # issue NAME SAN
  local name=$1 san=$2
  [ -f "$OUT/$name.key" ] && return 0
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$OUT/$name.key" -out "$OUT/$name.csr" -subj "/O=Poricov/CN=$name.$SWARM.poricov" 2>/dev/null
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' \
    "$san" > "$OUT/$name.ext"
  openssl x509 -req -in "$OUT/$name.csr" -CA "$OUT/ca.pem" -CAkey "$OUT/ca.key" -CAcreateserial \
    -days "$DAYS" -out "$OUT/$name.pem" -extfile "$OUT/$name.ext" 2>/dev/null
  rm -f "$OUT/$name.csr" "$OUT/$name.ext"
}
issue router "$SAN"
issue agent "DNS:agent.$SWARM.poricov"
if [ "$AGENTS" -gt 0 ]; then
  issue supervisor "DNS:supervisor.$SWARM.poricov"
  for i in $(seq 1 "$AGENTS"); do issue "agent-$i" "DNS:agent-$i.$SWARM.poricov"; done
fi
for name in "$@"; do
  if ! [[ "$name" =~ ^[A-Za-z0-9_-]{1,32}$ ]]; then
    echo "error: certificate name '$name' must be 1-32 characters of [A-Za-z0-9_-]" >&2
    exit 2
  fi
  issue "$name" "DNS:$name.$SWARM.poricov"
done
chmod 0644 "$OUT"/*.pem

json_list() {  # "a,b" -> "a", "b"
  local IFS=, out="" x
  for x in $1; do out="$out\"$x\", "; done
  printf '%s' "${out%, }"
}

# Per-agent ACL pieces (--agents N): rules, subjects and policies of agents 1..N.
MEMBERS="\"agent.$SWARM.poricov\", \"router.$SWARM.poricov\""
AGENT_RULES=""
AGENT_SUBJECTS=""
AGENT_POLICIES=""
if [ "$AGENTS" -gt 0 ]; then
  MEMBERS="$MEMBERS, \"supervisor.$SWARM.poricov\""
  AGENT_RULES=$'\n'$(cat <<JSON
      {
        id: "swarm-read",
        permission: "allow",
        flows: ["ingress", "egress"],
        messages: ["declare_subscriber", "query", "declare_queryable", "reply",
                   "declare_liveliness_subscriber", "liveliness_query"],
        key_exprs: ["poricov/$SWARM/**"],
      },
      {
        id: "swarm-deliver",
        permission: "allow",
        flows: ["egress"],
        messages: ["put", "delete", "liveliness_token"],
        key_exprs: ["poricov/$SWARM/**"],
      },
      {
        id: "swarm-shared-write",
        permission: "allow",
        flows: ["ingress"],
        messages: ["put", "delete"],
        key_exprs: ["poricov/$SWARM/ring", "poricov/$SWARM/patch/**"],
      },
JSON
)
  for i in $(seq 1 "$AGENTS"); do
    AGENT_RULES="$AGENT_RULES
      {
        id: \"agent-$i-own\",
        permission: \"allow\",
        flows: [\"ingress\"],
        messages: [\"put\", \"delete\", \"liveliness_token\"],
        key_exprs: [\"poricov/$SWARM/agent/$i/**\", \"poricov/$SWARM/metrics/$i\", \"poricov/$SWARM/alive/$i\"],
      },"
    AGENT_SUBJECTS="$AGENT_SUBJECTS
      { id: \"agent-$i\", cert_common_names: [\"agent-$i.$SWARM.poricov\"] },"
    AGENT_POLICIES="$AGENT_POLICIES
      { id: \"agent-$i-keys\", rules: [\"swarm-read\", \"swarm-deliver\", \"swarm-shared-write\", \"agent-$i-own\"], subjects: [\"agent-$i\"] },"
  done
fi

cat > "$OUT/router.json5" <<JSON
// Poricov secure router of swarm "$SWARM" (written by deploy/certs.sh): mutual TLS, and only
// certificates agent.$SWARM.poricov / router.$SWARM.poricov (and supervisor.$SWARM.poricov with
// per-agent certificates) may put, subscribe, declare or query liveliness under
// poricov/$SWARM/**; agent-I.$SWARM.poricov (per-agent, $AGENTS of them) reads everything of the
// swarm but writes only its own keys and the shared ones. Everything else is denied.
// Start it: poricov router --config $OUT/router.json5
{
  mode: "router",
  listen: { endpoints: ["$LISTEN"] },
  connect: {
    endpoints: [$(json_list "$CONNECT")],
    timeout_ms: -1,
    exit_on_failure: false,
    retry: { period_init_ms: 100, period_max_ms: 2000, period_increase_factor: 2 },
  },
  scouting: { multicast: { enabled: false }, gossip: { enabled: true } },
  transport: {
    link: {
      tls: {
        root_ca_certificate: "$OUT/ca.pem",
        listen_certificate: "$OUT/router.pem",
        listen_private_key: "$OUT/router.key",
        connect_certificate: "$OUT/router.pem",
        connect_private_key: "$OUT/router.key",
        enable_mtls: true,
        verify_name_on_connect: true,
      },
      tx: { lease: 3000, keep_alive: 4 },
    },
  },
  access_control: {
    enabled: true,
    default_permission: "deny",
    rules: [
      {
        id: "swarm-keys",
        permission: "allow",
        flows: ["ingress", "egress"],
        messages: ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                   "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
        key_exprs: ["poricov/$SWARM/**"],
      },$AGENT_RULES
    ],
    subjects: [
      { id: "swarm-members", cert_common_names: [$MEMBERS] },$AGENT_SUBJECTS
    ],
    policies: [
      { id: "members-on-swarm-keys", rules: ["swarm-keys"], subjects: ["swarm-members"] },$AGENT_POLICIES
    ],
  },
}
JSON

client_config() {  # client_config NAME: a Zenoh client over mTLS with NAME's certificate
cat > "$OUT/$1.json5" <<JSON
// Poricov secure client "$1" of swarm "$SWARM" (written by deploy/certs.sh): a Zenoh client of
// the router over mutual TLS. poricov agent --zenoh-config $OUT/$1.json5 ...
// (--connect tls/<router host>:<port> overrides the endpoint below; the router certificate
// must name that host: PORICOV_SAN when making the certificates.)
{
  mode: "client",
  connect: {
    endpoints: ["$LISTEN"],
    timeout_ms: 10000,
    exit_on_failure: true,
    retry: { period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 },
  },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
      tls: {
        root_ca_certificate: "$OUT/ca.pem",
        connect_certificate: "$OUT/$1.pem",
        connect_private_key: "$OUT/$1.key",
        enable_mtls: true,
        verify_name_on_connect: true,
      },
      tx: { lease: 3000, keep_alive: 4 },
    },
  },
}
JSON
}
client_config agent
if [ "$AGENTS" -gt 0 ]; then
  client_config supervisor
  for i in $(seq 1 "$AGENTS"); do client_config "agent-$i"; done
fi
for name in "$@"; do client_config "$name"; done
chmod 0644 "$OUT"/*.json5
PER=""
[ "$AGENTS" -gt 0 ] && PER=", supervisor, agent-1..agent-$AGENTS"
echo "swarm $SWARM: CA, router, agent$PER${*:+, $*} certificates and router.json5, agent.json5 in $OUT"
