# phonepose in one image: the built web app and the server. `docker compose up` runs it.
FROM node:20-bookworm-slim AS web
WORKDIR /app/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web/ ./
COPY shared/ /app/shared/
RUN npm run build

FROM python:3.11-slim-bookworm
WORKDIR /app
COPY server/ server/
COPY shared/ shared/
RUN pip install --no-cache-dir ./server
COPY --from=web /app/web/dist web/dist
ENV PHONEPOSE_WEB_DIST=/app/web/dist \
    PHONEPOSE_RECORDINGS=/data/recordings \
    PHONEPOSE_STATE_DIR=/data/state \
    PHONEPOSE_HTTP_HOST=0.0.0.0
VOLUME ["/data"]
EXPOSE 8000 8443
CMD ["phonepose", "serve"]
