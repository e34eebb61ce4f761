#!/bin/sh
# Identities for the Zenoh router's access control (docs/deployment.md, "Router access control and TLS").
#
#   docker/make-secrets.sh [OUT_DIR] [IDENTITY...]      (default: docker/secrets  gcs x1 x2 x3 viewer)
#
# Writes, with openssl only:
#   OUT/ca/ca.pem, ca.key            a throwaway certificate authority: keep ca.key off the vehicles
#   OUT/zenohd/                      the router's files, mounted at /etc/zenoh/secrets by docker/compose.yaml:
#       ca.pem, cert.pem, key.pem       its TLS certificate (CN zenohd; names from XWING_ROUTER_SAN)
#       credentials.txt                 user:password lines for user/password authentication
#   OUT/ID/                          one folder per identity, mounted at /etc/xwing/zenoh in that service only:
#       ca.pem, cert.pem, key.pem       a client certificate whose common name is ID (mutual TLS)
#       usrpwd.json5                    Zenoh client config: user ID and its password (docker/zenohd.json5)
#       tls.json5                       Zenoh client config: mutual TLS with the files above (docker/zenohd-tls.json5)
#       bus.key                         the bus key (flight/busauth.py): every identity but viewer; the same key
#                                       in each (OUT/bus.key), so only the gcs and the vehicles' processes command
#       mavlink.key                     a vehicle's own MAVLink 2 signing key (sim and flight of it share it);
#                                       every identity but gcs and viewer
#
# The access control rules name the identities: gcs (commands), x1, x2, x3 ... (one per vehicle: sim and
# flight of a vehicle share it), viewer (read only). An identity the router's rules do not name can
# connect but is denied everything. Existing files are kept: delete OUT to start again.
#
# Environment:
#   XWING_ROUTER_SAN      names the router's certificate is valid for (default DNS:zenohd,DNS:localhost,IP:127.0.0.1);
#                         add the ground machine's name or address, e.g. DNS:ground.lab,IP:192.168.1.10
#   XWING_SECRETS_MOUNT   where the identity folder is mounted in its container (default /etc/xwing/zenoh)
#   XWING_SECRETS_OWNER   chown the identity folders to this uid:gid (the images run as 10001:10001)
#   XWING_CERT_DAYS       validity of the certificates in days (default 365)
set -eu

OUT=${1:-$(dirname "$0")/secrets}
if [ $# -gt 0 ]; then shift; fi
if [ $# -eq 0 ]; then set -- gcs x1 x2 x3 viewer; fi
SAN=${XWING_ROUTER_SAN:-DNS:zenohd,DNS:localhost,IP:127.0.0.1}
MOUNT=${XWING_SECRETS_MOUNT:-/etc/xwing/zenoh}
DAYS=${XWING_CERT_DAYS:-365}

command -v openssl >/dev/null || { echo "make-secrets: openssl is needed" >&2; exit 2; }
umask 077
mkdir -p "$OUT/ca" "$OUT/zenohd"
EXT=$(mktemp)
trap 'rm -f "$EXT" "$OUT"/*.csr' EXIT

# key FILE: a P-256 private key (PKCS#8 PEM), unless FILE exists.
key() { [ -f "$1" ] || openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

# sign CN KEY CERT EXTENSIONS: a certificate for KEY with common name CN, signed by the CA.
sign() {
    [ -f "$3" ] && return 0
    printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" "$4" >"$EXT"
    openssl req -new -key "$2" -subj "/CN=$1" -out "$OUT/$1.csr"
    openssl x509 -req -in "$OUT/$1.csr" -CA "$OUT/ca/ca.pem" -CAkey "$OUT/ca/ca.key" -set_serial "0x$(openssl rand -hex 8)" \
        -days "$DAYS" -sha256 -extfile "$EXT" -out "$3" 2>/dev/null
}

key "$OUT/ca/ca.key"
[ -f "$OUT/ca/ca.pem" ] || openssl req -x509 -new -key "$OUT/ca/ca.key" -subj "/CN=xwing-ca" -days $((DAYS * 10)) \
    -sha256 -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$OUT/ca/ca.pem"

key "$OUT/zenohd/key.pem"
sign zenohd "$OUT/zenohd/key.pem" "$OUT/zenohd/cert.pem" "extendedKeyUsage=serverAuth
subjectAltName=$SAN"
cp "$OUT/ca/ca.pem" "$OUT/zenohd/ca.pem"
touch "$OUT/zenohd/credentials.txt"
[ -f "$OUT/bus.key" ] || openssl rand -hex 32 >"$OUT/bus.key"

for id in "$@"; do
    case $id in *[!A-Za-z0-9_-]*|"") echo "make-secrets: identity '$id': letters, digits, - and _ only" >&2; exit 2;; esac
    dir="$OUT/$id"
    mkdir -p "$dir"
    key "$dir/key.pem"
    sign "$id" "$dir/key.pem" "$dir/cert.pem" "extendedKeyUsage=clientAuth"
    cp "$OUT/ca/ca.pem" "$dir/ca.pem"
    if ! grep -q "^$id:" "$OUT/zenohd/credentials.txt"; then
        printf '%s:%s\n' "$id" "$(openssl rand -hex 24)" >>"$OUT/zenohd/credentials.txt"
    fi
    password=$(sed -n "s/^$id://p" "$OUT/zenohd/credentials.txt")
    case $id in
        viewer) ;;
        gcs) cp "$OUT/bus.key" "$dir/bus.key" ;;
        *) cp "$OUT/bus.key" "$dir/bus.key"; [ -f "$dir/mavlink.key" ] || openssl rand -hex 32 >"$dir/mavlink.key" ;;
    esac
    cat >"$dir/usrpwd.json5" <<EOF
// Zenoh client config of identity '$id' against docker/zenohd.json5 (user/password). Secret: mode 0600.
// The xwing command line adds --zenoh-mode client --zenoh-connect ROUTER.
{
  scouting: { multicast: { enabled: false } },
  transport: { auth: { usrpwd: { user: "$id", password: "$password" } } },
}
EOF
    cat >"$dir/tls.json5" <<EOF
// Zenoh client config of identity '$id' against docker/zenohd-tls.json5 (mutual TLS: the router
// reads the common name '$id' off cert.pem). The xwing command line adds --zenoh-mode client
// --zenoh-connect tls/ROUTER:7447.
{
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
      tls: {
        root_ca_certificate: "$MOUNT/ca.pem",
        enable_mtls: true,
        connect_certificate: "$MOUNT/cert.pem",
        connect_private_key: "$MOUNT/key.pem",
        verify_name_on_connect: true,
      },
    },
  },
}
EOF
    if [ -n "${XWING_SECRETS_OWNER:-}" ]; then chown -R "$XWING_SECRETS_OWNER" "$dir"; fi
done
echo "make-secrets: wrote $OUT (router: $OUT/zenohd; identities: $*)"
