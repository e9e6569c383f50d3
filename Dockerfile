# Production image: the FastAPI service with the built frontend.
FROM python:3.11-slim
WORKDIR /app
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY bench ./bench
RUN pip install --no-cache-dir .
COPY migrations ./migrations
COPY alembic.ini ./
EXPOSE 8000
# exec: the server must be PID 1 to receive docker stop's SIGTERM (a shell does not pass it
# on), so it drains (sessions end, learners saved as policies, every tick flushed).
CMD ["sh", "-c", "alembic upgrade head && exec python -m backend"]
