#!/usr/bin/env bash
# Make an SROS2 keystore with openssl only (no ROS install), laid out as
# `ros2 security create_keystore KEYSTORE` and `ros2 security create_enclave KEYSTORE ENCLAVE`
# make it, so `ROS_SECURITY_KEYSTORE=KEYSTORE ROS_SECURITY_ENABLE=true` and
# `--ros-args --enclave ENCLAVE` work for knr and for ROS 2 nodes alike:
#
#   KEYSTORE/public/ca.cert.pem            one self-signed CA (prime256v1), as sros2 makes it,
#   KEYSTORE/public/{identity,permissions}_ca.cert.pem -> ca.cert.pem
#   KEYSTORE/private/ca.key.pem            the CA's key (keep it off the robot)
#   KEYSTORE/private/{identity,permissions}_ca.key.pem -> ca.key.pem
#   KEYSTORE/enclaves/governance.{xml,p7s} domain rules, S/MIME signed by the permissions CA
#   KEYSTORE/enclaves/ENCLAVE/{cert,key}.pem          identity, subject CN=ENCLAVE
#   KEYSTORE/enclaves/ENCLAVE/permissions.{xml,p7s}   grant for CN=ENCLAVE, signed
#   KEYSTORE/enclaves/ENCLAVE/{identity_ca.cert.pem,permissions_ca.cert.pem,governance.p7s}
#                                                      relative links, as sros2 makes them
#
# usage: make_keystore.sh KEYSTORE [--no-publish TOPIC[,TOPIC...]] ENCLAVE...
#   An existing keystore keeps its CA and governance; enclaves are (re)made. By default an
#   enclave may publish and subscribe every topic on domains 0-232 (what `create_enclave` grants
#   without a policy). `--no-publish rt/knr/command` before an enclave denies it those DDS topics
#   (rt/ = ROS topics, rq/ rr/ = service requests and replies), e.g. a monitoring enclave.
#   Governance as sros2's: no unauthenticated participants, join access control, discovery and
#   liveliness encrypted, RTPS signed, every topic access-controlled, data and metadata encrypted.
set -euo pipefail
usage() { echo "usage: $0 KEYSTORE [--no-publish TOPIC[,TOPIC...]] ENCLAVE..." >&2; exit 2; }
[ $# -ge 2 ] || usage
command -v openssl >/dev/null || { echo "make_keystore.sh: openssl is not installed" >&2; exit 1; }
ks=$1; shift
mkdir -p "$ks/public" "$ks/private" "$ks/enclaves"
ks=$(cd "$ks" && pwd)
days=3650
now=$(date -u +%Y-%m-%dT%H:%M:%S)
later=$(date -u -d "+$days days" +%Y-%m-%dT%H:%M:%S)

# a distinguished name through a config file: CN=/knr/controller has slashes that -subj would split
dn_conf() { printf '[req]\nprompt = no\ndistinguished_name = dn\n[dn]\nCN = %s\n' "$1"; }

sign() { # sign XML -> P7S (S/MIME, detached, text), with the permissions CA
  openssl smime -sign -text -in "$1" -out "$2" \
    -signer "$ks/public/permissions_ca.cert.pem" -inkey "$ks/private/permissions_ca.key.pem"
}

make_ca() {
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$ks/private/ca.key.pem"
  openssl req -x509 -new -key "$ks/private/ca.key.pem" -out "$ks/public/ca.cert.pem" \
    -days "$days" -sha256 -config <(dn_conf sros2CA) \
    -addext basicConstraints=critical,CA:TRUE,pathlen:1
  for r in identity_ca permissions_ca; do
    ln -sf ca.cert.pem "$ks/public/$r.cert.pem"
    ln -sf ca.key.pem "$ks/private/$r.key.pem"
  done
}

governance_xml() {
  cat <<'EOF'
<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-Security/20170801/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains>
        <id_range>
          <min>0</min>
          <max>232</max>
        </id_range>
      </domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
EOF
}

permissions_xml() { # ENCLAVE DENIED_TOPICS(comma list, may be empty)
  cat <<EOF
<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-Security/20170801/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="$1">
      <subject_name>CN=$1</subject_name>
      <validity>
        <not_before>$now</not_before>
        <not_after>$later</not_after>
      </validity>
EOF
  if [ -n "$2" ]; then
    printf '      <deny_rule>\n        <domains><id_range><min>0</min><max>232</max></id_range></domains>\n'
    printf '        <publish>\n          <topics>\n'
    tr ',' '\n' <<<"$2" | while read -r t; do printf '            <topic>%s</topic>\n' "$t"; done
    printf '          </topics>\n        </publish>\n      </deny_rule>\n'
  fi
  cat <<EOF
      <allow_rule>
        <domains><id_range><min>0</min><max>232</max></id_range></domains>
        <publish><topics><topic>*</topic></topics></publish>
        <subscribe><topics><topic>*</topic></topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
EOF
}

make_enclave() { # ENCLAVE DENIED_TOPICS
  local name=$1 dir rel
  case "$name" in /*) ;; *) echo "make_keystore.sh: enclave '$name' must start with /" >&2; exit 2 ;; esac
  dir="$ks/enclaves${name}"
  mkdir -p "$dir"
  # relative path from the enclave back to the keystore root (sros2 links relatively)
  rel=$(realpath --relative-to="$dir" "$ks")
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$dir/key.pem"
  openssl req -new -key "$dir/key.pem" -out "$dir/req.csr.pem" -config <(dn_conf "$name")
  openssl x509 -req -in "$dir/req.csr.pem" -CA "$ks/public/identity_ca.cert.pem" \
    -CAkey "$ks/private/identity_ca.key.pem" -set_serial "0x$(openssl rand -hex 8)" \
    -days "$days" -sha256 -out "$dir/cert.pem" 2>/dev/null
  rm -f "$dir/req.csr.pem"
  permissions_xml "$name" "$2" >"$dir/permissions.xml"
  sign "$dir/permissions.xml" "$dir/permissions.p7s"
  ln -sf "$rel/public/identity_ca.cert.pem" "$dir/identity_ca.cert.pem"
  ln -sf "$rel/public/permissions_ca.cert.pem" "$dir/permissions_ca.cert.pem"
  ln -sf "$rel/enclaves/governance.p7s" "$dir/governance.p7s"
  echo "enclave $name: $dir"
}

if [ ! -f "$ks/public/ca.cert.pem" ]; then
  make_ca
  governance_xml >"$ks/enclaves/governance.xml"
  sign "$ks/enclaves/governance.xml" "$ks/enclaves/governance.p7s"
  echo "keystore: $ks (new CA)"
fi
deny=""
while [ $# -gt 0 ]; do
  case "$1" in
    --no-publish) [ $# -ge 2 ] || usage; deny=$2; shift 2 ;;
    -*) usage ;;
    *) make_enclave "$1" "$deny"; deny=""; shift ;;
  esac
done
