"""seo-pki: the fleet's certificates — a CA, and one certificate per vehicle, edge server, plant or router.

    seo-pki init DIR                              # DIR/ca.pem; the CA key in DIR/ca/ca.key (0600)
    seo-pki issue DIR ego1 --role vehicle         # DIR/ego1/: ego1.pem (CN ego1, URI seod:vehicle:ego1), ego1.key, ca.pem
    seo-pki dev DIR [--config C | --fleet]        # the CA and the certificates seo-run (or seo-fleet) uses
    seo-pki show DIR/ego1/ego1.pem                # name, role, validity (JSON)
    seo-pki secoc DIR [--dbc config/seod.dbc]     # SecOC pair keys DIR/secoc/<sender>-<receiver>.key, if missing

`issue` refuses a role other than the one the roster (`--roster`, default config/fleet.yaml) gives the
id, and a revoked id; validity is at most 397 days for a node (and never past the CA), 3650 for the CA.
`--ca-passphrase-file FILE` encrypts the CA key at `init` and unlocks it at `issue`. Private keys are
written 0600, each node's files in a 0700 directory of their own, never overwritten; an existing
directory that others can enter is refused, not chmod-ed. Keep it all out of version control (out/ is
ignored). Exit codes: 0 done, 2 a usage or PKI error (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from seod_drivers.secoc_keys import provision as secoc_keys
from seod_tools import cli

from seod.config import DEFAULT_CONFIG, ConfigError, load_config
from seod.pki import MAX_CA_DAYS, MAX_NODE_DAYS, ROLES, PkiError, Role, ensure, init_ca, inspect, issue
from seod.roster import DEFAULT_ROSTER, Roster, load_roster


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-pki", __doc__.split("\n\n")[0])
    sub = cli.subparsers(p)
    p_init = sub.add_parser("init", help="create the CA in DIR")
    p_init.add_argument("dir", type=Path, help="the PKI directory")
    p_init.add_argument(
        "--days", type=cli.positive_int, default=MAX_CA_DAYS, help=f"validity (default and max {MAX_CA_DAYS})"
    )
    p_issue = sub.add_parser("issue", help="issue DIR/NAME/NAME.pem and its key")
    p_issue.add_argument("dir", type=Path, help="the PKI directory (with the CA)")
    p_issue.add_argument("name", help="the node's id: certificate CN, SAN URI and directory name")
    p_issue.add_argument(
        "--role", choices=ROLES, required=True, help="what the node is (must match the roster)"
    )
    p_issue.add_argument(
        "--days", type=cli.positive_int, default=365, help=f"validity (default 365, max {MAX_NODE_DAYS})"
    )
    p_issue.add_argument("--san", action="append", default=[], help="extra DNS name or IP (repeatable; default: loopback names only)")
    p_issue.add_argument(
        "--roster", type=cli.existing_file, default=DEFAULT_ROSTER, help="fleet roster (YAML)"
    )
    for sp in (p_init, p_issue):
        sp.add_argument("--ca-passphrase-file", type=cli.existing_file, default=None,
                        help="the CA key's passphrase (first line of FILE): encrypts it at init, unlocks it at issue "
                        "(default: none, the key unencrypted)")  # fmt: skip
    p_dev = sub.add_parser("dev", help="a development PKI for what one topology runs (idempotent)")
    p_dev.add_argument("dir", type=Path, help="the PKI directory")
    p_dev.add_argument(
        "--config", type=cli.existing_file, default=None, help="seo-run's config (default: the shipped one)"
    )
    p_dev.add_argument(
        "--fleet", action="store_true", help="every roster node (what seo-fleet runs, with its router)"
    )
    p_dev.add_argument(
        "--roster", type=cli.existing_file, default=None, help="fleet roster (default: the config's)"
    )
    p_secoc = sub.add_parser("secoc", help="SecOC keys (AES-128, one per sender/receiver pair of the DBC), if missing")
    p_secoc.add_argument("dir", type=Path, help="the PKI directory (keys go to DIR/secoc/, mode 0600)")
    p_secoc.add_argument("--dbc", type=cli.existing_file, default=None, help="CAN database (default: seod.dbc)")
    p_show = sub.add_parser("show", help="print a certificate's name, role and validity as JSON")
    p_show.add_argument("certificate", type=cli.existing_file, help="a NAME.pem file")
    return p


def run_nodes(config_path: Path | None, roster: Roster) -> dict[str, Role]:
    """The identities `seo-run --config C` uses: the vehicle, the edge it offloads to, the roster's first plant."""
    config = load_config(config_path or DEFAULT_CONFIG)
    nodes: dict[str, Role] = {config.vehicle: "vehicle", config.offload.edge_id: "edge"}
    if roster.plants:
        nodes[roster.plants[0]] = "plant"
    for name, role in nodes.items():
        roster.require(name, role)
    return nodes


def _passphrase(path: Path | None) -> bytes | None:
    if path is None:
        return None
    text = path.read_text().splitlines()
    if not text or not text[0]:
        raise PkiError(f"{path}: an empty passphrase")
    return text[0].encode()


def run_pki(args: argparse.Namespace) -> int:
    try:
        if args.command == "init":
            cert, key = init_ca(args.dir, days=args.days, passphrase=_passphrase(args.ca_passphrase_file))
            print(f"seo-pki: CA {cert} (key {key}, mode 0600)")
        elif args.command == "issue":
            roster = load_roster(args.roster)
            roster.require(args.name, args.role)
            identity = issue(args.dir, args.name, role=args.role, days=args.days, sans=args.san,
                             passphrase=_passphrase(args.ca_passphrase_file))  # fmt: skip
            print(f"seo-pki: {args.role} {args.name}: {identity.certificate} (key {identity.private_key})")
        elif args.command == "dev":
            from seod.offload.session import roster_of

            roster = load_roster(args.roster) if args.roster else roster_of(load_config(args.config or DEFAULT_CONFIG))
            nodes = roster.nodes() if args.fleet else run_nodes(args.config, roster)
            issued = ensure(args.dir, nodes)
            print(f"seo-pki: {args.dir}: issued {', '.join(issued) if issued else 'nothing (all present)'}")
        elif args.command == "secoc":
            print(f"seo-pki: {args.dir / 'secoc'}: created {', '.join(secoc_keys(args.dir, args.dbc)) or 'nothing (all present)'}")
        else:
            info = inspect(args.certificate)
            print(json.dumps({
                "name": info.name, "role": info.role, "issuer": info.issuer,
                "not_before": info.not_before.isoformat(), "not_after": info.not_after.isoformat(),
                "expired": info.expired, "uris": list(info.uris),
            }))  # fmt: skip
    except ConfigError as exc:
        raise cli.UsageError(str(exc)) from None
    except (PkiError, OSError, ValueError) as exc:
        raise cli.UsageError(str(exc)) from None
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), run_pki, argv)


if __name__ == "__main__":
    raise SystemExit(main())
