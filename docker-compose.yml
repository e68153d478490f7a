# docker compose up: the same app as `make run`, with trials and the TLS certificate on a volume.
# The laptop opens http://localhost:8000/, phones open https://<this machine's LAN address>:8443/phone/.
# Inside a container the server cannot see the host's LAN address: set PHONEPOSE_PUBLIC_HOST so
# the printed phone URL, its QR code and the certificate name the address phones will use.
services:
  phonepose:
    build: .
    ports:
      - "127.0.0.1:8000:8000"   # laptop viewer, plain HTTP, this machine only
      - "8443:8443"             # phones on the LAN, HTTPS
    environment:
      PHONEPOSE_PUBLIC_HOST: ${PHONEPOSE_PUBLIC_HOST:-}
    volumes:
      - phonepose-data:/data
    restart: unless-stopped
volumes:
  phonepose-data:
