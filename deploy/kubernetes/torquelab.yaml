# torquelab on Kubernetes: two API nodes, a Deployment of workers, PostgreSQL for the job
# queue and an S3 endpoint for studies' Parquet tables (docs/scale.md).
#
#   docker build -t torquelab:local .            # the repository's Dockerfile
#   kubectl apply -f deploy/kubernetes/torquelab.yaml
#   kubectl -n torquelab port-forward svc/torquelab-api 8080:8080
#   kubectl -n torquelab scale deployment/torquelab-worker --replicas=16
#
# PostgreSQL and MinIO here are single pods for a trial; in production point
# TORQUELAB_DATABASE_URL at the PostgreSQL you operate and TORQUELAB_RESULTS_URL and the
# AWS_* settings at your object store (S3, GCS via gs://, Azure via az://), and drop those two.
# A worker that is killed (a preempted node, an OOM kill) loses nothing: its runs and shards
# are claimed again once their leases (TORQUELAB_LEASE_S, 30 s) run out.
#
# Workers are a Deployment: they wait for work. (An Indexed Job of workers would need a worker
# that exits once the queue is empty, which `torquelab worker` does not do yet.)
apiVersion: v1
kind: Namespace
metadata:
  name: torquelab
---
apiVersion: v1
kind: Secret
metadata:
  name: torquelab
  namespace: torquelab
stringData:
  TORQUELAB_DATABASE_URL: postgres://torquelab:torquelab@torquelab-postgres:5432/torquelab
  AWS_ACCESS_KEY_ID: torquelab
  AWS_SECRET_ACCESS_KEY: torquelab-objects
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: torquelab
  namespace: torquelab
data:
  TORQUELAB_RESULTS_URL: s3://studies/torquelab
  AWS_ENDPOINT_URL: http://torquelab-objects:9000
  AWS_ALLOW_HTTP: "true"
  AWS_REGION: us-east-1
  TORQUELAB_RESULT_TTL_S: "604800"
  TORQUELAB_LOG: info
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: torquelab-api
  namespace: torquelab
spec:
  replicas: 2
  selector:
    matchLabels: {app: torquelab-api}
  template:
    metadata:
      labels: {app: torquelab-api}
    spec:
      terminationGracePeriodSeconds: 40
      containers:
        - name: api
          image: torquelab:local
          args: ["serve", "--api-only"]
          envFrom:
            - secretRef: {name: torquelab}
            - configMapRef: {name: torquelab}
          ports:
            - {name: http, containerPort: 8080}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 15
          resources:
            requests: {cpu: 500m, memory: 256Mi}
            limits: {memory: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: torquelab-api
  namespace: torquelab
spec:
  selector: {app: torquelab-api}
  ports:
    - {name: http, port: 8080, targetPort: http}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: torquelab-worker
  namespace: torquelab
spec:
  replicas: 4
  selector:
    matchLabels: {app: torquelab-worker}
  template:
    metadata:
      labels: {app: torquelab-worker}
    spec:
      # The grace period covers TORQUELAB_GRACE_PERIOD_S (30 s): held runs finish or go back.
      terminationGracePeriodSeconds: 40
      containers:
        - name: worker
          image: torquelab:local
          args: ["worker"]
          envFrom:
            - secretRef: {name: torquelab}
            - configMapRef: {name: torquelab}
          env:
            # One simulation thread per requested core.
            - name: TORQUELAB_WORKERS
              value: "2"
          ports:
            - {name: http, containerPort: 8080}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 15
          resources:
            requests: {cpu: "2", memory: 512Mi}
            limits: {memory: 1Gi}
---
# Workers for one large study instead of (or beside) the Deployment: submit the study to the
# API first, then apply this Job; each of its pods works the queue and exits 0 once it has had
# nothing to run for a minute, so the Job completes when the study does.
apiVersion: batch/v1
kind: Job
metadata:
  name: torquelab-study-workers
  namespace: torquelab
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 4
  template:
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 40
      containers:
        - name: worker
          image: torquelab:local
          args: ["worker", "--exit-when-idle-s", "60"]
          envFrom:
            - secretRef: {name: torquelab}
            - configMapRef: {name: torquelab}
          env:
            - name: TORQUELAB_WORKERS
              value: "2"
          resources:
            requests: {cpu: "2", memory: 512Mi}
            limits: {memory: 1Gi}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: torquelab-postgres
  namespace: torquelab
spec:
  serviceName: torquelab-postgres
  replicas: 1
  selector:
    matchLabels: {app: torquelab-postgres}
  template:
    metadata:
      labels: {app: torquelab-postgres}
    spec:
      containers:
        - name: postgres
          image: postgres:15-bookworm
          env:
            - {name: POSTGRES_USER, value: torquelab}
            - {name: POSTGRES_PASSWORD, value: torquelab}
            - {name: POSTGRES_DB, value: torquelab}
          ports:
            - {name: postgres, containerPort: 5432}
          readinessProbe:
            exec:
              command: ["pg_isready", "-U", "torquelab", "-d", "torquelab"]
            periodSeconds: 2
          volumeMounts:
            - {name: pgdata, mountPath: /var/lib/postgresql/data}
  volumeClaimTemplates:
    - metadata:
        name: pgdata
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 10Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: torquelab-postgres
  namespace: torquelab
spec:
  selector: {app: torquelab-postgres}
  ports:
    - {name: postgres, port: 5432, targetPort: postgres}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: torquelab-objects
  namespace: torquelab
spec:
  replicas: 1
  selector:
    matchLabels: {app: torquelab-objects}
  template:
    metadata:
      labels: {app: torquelab-objects}
    spec:
      containers:
        - name: minio
          image: minio/minio:latest
          args: ["server", "/data"]
          env:
            - {name: MINIO_ROOT_USER, value: torquelab}
            - {name: MINIO_ROOT_PASSWORD, value: torquelab-objects}
          ports:
            - {name: s3, containerPort: 9000}
          readinessProbe:
            httpGet: {path: /minio/health/ready, port: s3}
            periodSeconds: 2
---
apiVersion: v1
kind: Service
metadata:
  name: torquelab-objects
  namespace: torquelab
spec:
  selector: {app: torquelab-objects}
  ports:
    - {name: s3, port: 9000, targetPort: s3}
---
# The bucket, made once.
apiVersion: batch/v1
kind: Job
metadata:
  name: torquelab-objects-bucket
  namespace: torquelab
spec:
  backoffLimit: 10
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: mc
          image: minio/mc:latest
          command:
            - sh
            - -c
            - mc alias set store http://torquelab-objects:9000 torquelab torquelab-objects && mc mb --ignore-existing store/studies
