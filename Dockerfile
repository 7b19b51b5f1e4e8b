# Live demo image: docker build -t hqp-surgery . && docker run --rm -p 8080:8080 hqp-surgery
# The install step is the README's ("pip install -e ."), so the fresh-install check covers it.
FROM python:3.11-slim

RUN useradd --create-home --uid 1000 surgeon
WORKDIR /home/surgeon/app
COPY --chown=surgeon:surgeon . .
USER surgeon
ENV PATH=/home/surgeon/.local/bin:$PATH \
    PYTHONUNBUFFERED=1
RUN pip install --user --no-cache-dir -e .

EXPOSE 8080
# Inside the container the server must listen on all interfaces to be reachable.
CMD ["python", "-m", "app", "--host", "0.0.0.0", "--port", "8080"]
