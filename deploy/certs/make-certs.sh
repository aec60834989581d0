#!/usr/bin/env bash
# make-certs.sh: the private certificate authority of a teleoperation deployment and the
# certificates it issues, one per machine role and one per operator.
#
# Run it on an offline workstation that you control, never on the router: the CA key
# (ca-key.pem) is what lets anyone mint an operator's certificate, so it stays on the machine
# that made it (better still, on removable media kept offline). Copy to each machine only its
# own certificate, its own key and ca.pem (deploy/README.md, "Certificates").
#
# Common names are what the access-control rules of deploy/zenoh/*.json5 match:
#   teleop-router            the router (serverAuth; subjectAltName = its host names)
#   teleop-slave-<robot>     the slave next to robot <robot> (clientAuth; with --robot-host
#                            also serverAuth and those names, for the LAN mTLS pair where the
#                            slave listens)
#   teleop-master-<name>     the master of operator <name> (clientAuth)
# Keys are ECDSA P-256, written with mode 0600. An existing CA in OUT_DIR is reused, so the
# script can add an operator later; an existing certificate or key is never overwritten.
set -euo pipefail

prog=$(basename "$0")

usage() {
  cat <<EOF
Usage: $prog [OPTIONS] --out OUT_DIR
       $prog ROUTER_HOST OUT_DIR        (same as --router ROUTER_HOST --robot baxter --out OUT_DIR)

Makes (or reuses) the CA in OUT_DIR and issues the certificates asked for.

Options:
  --out DIR            where the CA and the certificates are (created, mode 0700)
  --router HOST        issue the router's certificate (CN teleop-router) valid for HOST,
                       a DNS name or an IP address; repeat for more names of the same router
  --robot NAME         issue a slave certificate (CN teleop-slave-NAME); repeatable
  --robot-host HOST    the slaves of this run also get serverAuth and subjectAltName HOST
                       (the robot computer's name on the LAN, for the mTLS peer-to-peer
                       pair); repeatable
  --operator NAME      issue an operator's master certificate (CN teleop-master-NAME);
                       repeatable
  --days N             validity of the certificates issued now, days (default 365)
  --not-after WHEN     end their validity at WHEN instead (anything GNU date -d reads, e.g.
                       "+30 seconds", or "1 day ago" for an already expired certificate,
                       which is what the deployment tests use)
  -h, --help           this text

NAME is 1 to 64 characters of [A-Za-z0-9_-] (the same rule as the protocol's robot names).
Files written in OUT_DIR:
  ca.pem, ca-key.pem                 the CA (ca-key.pem NEVER leaves this machine)
  router.pem, router-key.pem         for the router
  slave-NAME.pem, slave-NAME-key.pem for the robot's computer
  master-NAME.pem, master-NAME-key.pem for operator NAME's laptop

Example (two operators, one robot, a router at router.example.org):
  $prog --out ./teleop-ca --router router.example.org --robot baxter \\
      --operator alice --operator bob
Adding an operator later, with the same CA:
  $prog --out ./teleop-ca --operator carol
EOF
}

die() {
  echo "$prog: $*" >&2
  echo "($prog --help for usage)" >&2
  exit 2
}

valid_name() { [[ "$1" =~ ^[A-Za-z0-9_-]{1,64}$ ]]; }
# A DNS name (letters, digits, hyphens, dots) or an IPv4/IPv6 address.
valid_host() { [[ "$1" =~ ^[A-Za-z0-9]([A-Za-z0-9.-]{0,252})$ || "$1" =~ ^[0-9A-Fa-f:]+$ ]]; }
is_ip() { [[ "$1" =~ ^[0-9]{1,3}(\.[0-9]{1,3}){3}$ || ( "$1" == *:* && "$1" =~ ^[0-9A-Fa-f:]+$ ) ]]; }

out=""
routers=()
robots=()
robot_hosts=()
operators=()
days=365
not_after=""
positional=()
while [ $# -gt 0 ]; do
  case "$1" in
    -h | --help) usage; exit 0 ;;
    --out | --router | --robot | --robot-host | --operator | --days | --not-after)
      [ $# -ge 2 ] || die "$1 needs a value"
      case "$1" in
        --out) out=$2 ;;
        --router) valid_host "$2" || die "--router: '$2' is not a host name or an IP address"; routers+=("$2") ;;
        --robot) valid_name "$2" || die "--robot: '$2' must be 1 to 64 characters of [A-Za-z0-9_-]"; robots+=("$2") ;;
        --robot-host) valid_host "$2" || die "--robot-host: '$2' is not a host name or an IP address"; robot_hosts+=("$2") ;;
        --operator) valid_name "$2" || die "--operator: '$2' must be 1 to 64 characters of [A-Za-z0-9_-]"; operators+=("$2") ;;
        --days) [[ "$2" =~ ^[1-9][0-9]{0,4}$ ]] || die "--days: '$2' is not a number of days (1-99999)"; days=$2 ;;
        --not-after) not_after=$2 ;;
      esac
      shift 2 ;;
    --) shift; positional+=("$@"); break ;;
    -*) die "unknown option '$1'" ;;
    *) positional+=("$1"); shift ;;
  esac
done

if [ ${#positional[@]} -gt 0 ]; then
  # The short form: ROUTER_HOST OUT_DIR.
  [ ${#positional[@]} -eq 2 ] || die "expected ROUTER_HOST OUT_DIR, or options only"
  [ -z "$out" ] || die "give the folder either as --out or as the second argument"
  valid_host "${positional[0]}" || die "'${positional[0]}' is not a host name or an IP address"
  routers+=("${positional[0]}")
  robots+=(baxter)
  out=${positional[1]}
fi
[ -n "$out" ] || die "--out OUT_DIR is required"
if [ ${#robot_hosts[@]} -gt 0 ] && [ ${#robots[@]} -eq 0 ]; then
  die "--robot-host needs --robot"
fi
if [ ${#routers[@]} -eq 0 ] && [ ${#robots[@]} -eq 0 ] && [ ${#operators[@]} -eq 0 ]; then
  die "nothing to issue: give --router, --robot and/or --operator"
fi
command -v openssl >/dev/null || die "openssl is required (apt-get install openssl)"

# Validity: from one hour ago (clocks of the machines differ a little) to --days or
# --not-after. GeneralizedTime, as openssl ca takes it.
stamp() { date -u -d "$1" +%Y%m%d%H%M%SZ 2>/dev/null; }
if [ -n "$not_after" ]; then
  end=$(stamp "$not_after") || die "--not-after: date cannot read '$not_after'"
  end_s=$(date -u -d "$not_after" +%s)
  start_s=$(( $(date -u +%s) - 3600 ))
  if [ "$end_s" -le "$start_s" ]; then start_s=$(( end_s - 86400 )); fi
  start=$(stamp "@$start_s")
else
  start=$(stamp "1 hour ago")
  end=$(stamp "+$days days")
fi

files=()
for r in "${robots[@]}"; do files+=("slave-$r.pem" "slave-$r-key.pem"); done
for o in "${operators[@]}"; do files+=("master-$o.pem" "master-$o-key.pem"); done
if [ ${#routers[@]} -gt 0 ]; then files+=(router.pem router-key.pem); fi
mkdir -p "$out"
chmod 700 "$out"
for f in "${files[@]}"; do
  [ ! -e "$out/$f" ] || die "$out/$f exists; refusing to overwrite it (move it away first)"
done

umask 077
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if [ -e "$out/ca.pem" ] || [ -e "$out/ca-key.pem" ]; then
  [ -e "$out/ca.pem" ] && [ -e "$out/ca-key.pem" ] \
    || die "$out has only one of ca.pem and ca-key.pem; both are needed to reuse the CA"
  openssl x509 -in "$out/ca.pem" -noout 2>/dev/null || die "$out/ca.pem is not a certificate"
  echo "$prog: reusing the CA in $out"
else
  openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -days 3650 -subj "/CN=teleop-ca" -keyout "$out/ca-key.pem" -out "$out/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" 2>"$work/err" \
    || { cat "$work/err" >&2; die "could not make the CA"; }
  echo "$prog: made a new CA in $out (ca-key.pem stays on this machine, offline)"
fi
chmod 600 "$out/ca-key.pem"
chmod 644 "$out/ca.pem"

# A throw-away openssl ca database: lets us set the validity dates exactly.
touch "$work/index.txt"
openssl rand -hex 16 > "$work/serial"
cat > "$work/ca.cnf" <<EOF
[ ca ]
default_ca = teleop
[ teleop ]
database = $work/index.txt
serial = $work/serial
new_certs_dir = $work
default_md = sha256
policy = any_cn
unique_subject = no
copy_extensions = none
[ any_cn ]
commonName = supplied
EOF

issue() { # issue FILE_STEM COMMON_NAME EXTENDED_KEY_USAGE [SUBJECT_ALT_NAMES]
  local stem=$1 cn=$2 eku=$3 san=${4:-}
  openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$cn" \
    -keyout "$out/$stem-key.pem" -out "$work/$stem.csr" 2>"$work/err" \
    || { cat "$work/err" >&2; die "could not make the key of $cn"; }
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature"
    echo "extendedKeyUsage=$eku"
    echo "subjectKeyIdentifier=hash"
    echo "authorityKeyIdentifier=keyid"
    if [ -n "$san" ]; then echo "subjectAltName=$san"; fi
  } > "$work/$stem.ext"
  openssl ca -batch -notext -rand_serial -config "$work/ca.cnf" \
    -cert "$out/ca.pem" -keyfile "$out/ca-key.pem" -startdate "$start" -enddate "$end" \
    -extfile "$work/$stem.ext" -in "$work/$stem.csr" -out "$out/$stem.pem" 2>"$work/err" \
    || { cat "$work/err" >&2; rm -f "$out/$stem-key.pem"; die "could not issue $cn"; }
  chmod 600 "$out/$stem-key.pem"
  chmod 644 "$out/$stem.pem"
  echo "$prog: issued $cn: $out/$stem.pem, key $out/$stem-key.pem (until $(openssl x509 -in "$out/$stem.pem" -noout -enddate | cut -d= -f2))"
}

sans() { # the subjectAltName value for the given hosts
  local list=() h
  for h in "$@"; do
    if is_ip "$h"; then list+=("IP:$h"); else list+=("DNS:$h"); fi
  done
  (IFS=,; echo "${list[*]}")
}

if [ ${#routers[@]} -gt 0 ]; then
  # serverAuth only: this router accepts clients and connects to nobody.
  issue router teleop-router serverAuth "$(sans "${routers[@]}")"
fi
for r in "${robots[@]}"; do
  if [ ${#robot_hosts[@]} -gt 0 ]; then
    issue "slave-$r" "teleop-slave-$r" "clientAuth,serverAuth" "$(sans "${robot_hosts[@]}")"
  else
    issue "slave-$r" "teleop-slave-$r" clientAuth
  fi
done
for o in "${operators[@]}"; do
  issue "master-$o" "teleop-master-$o" clientAuth
done
echo "$prog: copy only each machine's own certificate, its key and ca.pem to it; ca-key.pem stays here"
